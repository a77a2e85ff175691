//! Faults on the MuJoCo robot (issue 24), as processes: `skillspring-mujoco` with its two
//! Franka Panda arms (effector 0 the right arm, 1 the left), each driven from its own command
//! board, on an iceoryx2 prefix of each test's own.
//!
//! - A reproducer SIGKILLed while its hand moves at 0.2 m/s or more: that arm is held within 3
//!   periods, its hand comes to rest within 5 cm of where it was at the kill and then moves
//!   less than 1 cm in 2 s, while the other arm's reproducer drives its hand on to its goal.
//! - The same with a 0.5 kg payload at the hands that the controller's model does not know: the
//!   hold keeps the hand within 2 cm of where it came to rest.
//! - A NaN command, written on effector 0's board by the test itself: refused, counted in
//!   `rejected_commands`, that arm held, the other arm (driven by the test too) unaffected.
//!
//! Without the built binary (`cargo build --release --workspace`) or the Franka assets of the
//! virtualenv's gymnasium-robotics (deploy/test.sh installs both), each test says why and skips,
//! or fails under `CI=true`. Timings are printed, never asserted: bounds are in states.

use std::path::{Path, PathBuf};
use std::process::Command as Run;
use std::time::{Duration, Instant};

use tokio::sync::MutexGuard;

use skillspring_proto::keys::Keys;
use skillspring_proto::shm::*;
use skillspring_proto::wire::ModelMessage;
use skillspring_test_support::models::{model_message, time_model};
use skillspring_test_support::session::{ask_json, listening_session, serial, serve_model};
use skillspring_test_support::shm::{iox_config, node, state_subscriber, Answer, StateLog};
use skillspring_test_support::*;

const T: Duration = Duration::from_secs(10);
/// The plant under test.
const MUJOCO: &str = "skillspring-mujoco";
/// The hold must come within this many periods after the one the last command drove.
const HOLD_PERIODS: u64 = 3;
/// The speed (m/s) the hand must have at the kill, and the one the test waits for before it
/// kills (higher, for the few milliseconds between the state seen and the kill).
const SPEED_AT_KILL: f64 = 0.2;
const KILL_SPEED: f64 = 0.25;
/// A hand is at rest below this speed (m/s).
const REST_SPEED: f64 = 0.005;
/// ... for at least this long.
const REST_FOR: Duration = Duration::from_millis(100);

/// Where each arm's hand starts and where its reach ends (m, the robot's frame): the right arm
/// (effector 0) on the right (y < 0), the left one mirrored, both reaching forward and in.
const STARTS: [[f64; 3]; 2] = [[0.25, -0.35, -0.2], [0.25, 0.35, -0.2]];
const GOALS: [[f64; 3]; 2] = [[0.55, -0.12, -0.05], [0.55, 0.12, -0.05]];

/// Why the MuJoCo robot cannot run here, if it cannot: the binary is not built or does not
/// run (the MuJoCo library missing), or the Franka assets are not installed.
fn unavailable() -> Option<String> {
    let exe = std::env::current_exe().expect("the test's own path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let bin = dir.join(MUJOCO);
    if !bin.exists() {
        return Some(format!(
            "{} is not built (cargo build --release --workspace; deploy/test.sh does)",
            bin.display()
        ));
    }
    match Run::new(&bin).arg("--help").output() {
        Ok(out) if out.status.success() => {}
        Ok(out) => {
            return Some(format!(
                "{} --help failed ({}): {}",
                bin.display(),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ))
        }
        Err(e) => return Some(format!("{} does not start: {e}", bin.display())),
    }
    if franka_assets().is_none() {
        return Some(format!(
            "the Franka assets of gymnasium-robotics are not in {}/lib/python3*/site-packages \
             (deploy/mujoco-setup.sh installs them; deploy/test.sh runs it)",
            venv().display()
        ));
    }
    None
}

/// Whether a test can run; if not, [`skip_or_fail`] says why (CI installs everything, so a
/// missing piece there is a failure).
fn mujoco_available() -> bool {
    let Some(why) = unavailable() else {
        return true;
    };
    skip_or_fail(&format!("the MuJoCo robot cannot run: {why}"));
    false
}

/// A MuJoCo test's own place, `None` when the robot cannot run here ([`mujoco_available`]
/// says why): the one-at-a-time lock ([`serial`]) held, and a fresh temp dir, a robot id and an
/// iceoryx2 prefix, each named after `tag`.
async fn place(tag: &str) -> Option<(MutexGuard<'static, ()>, PathBuf, String, String)> {
    if !mujoco_available() {
        return None;
    }
    let one_at_a_time = serial().await;
    let dir = temp_dir(&format!("mujoco-{tag}"));
    let iox_prefix = format!("sklmj{}{tag}_", std::process::id());
    Some((one_at_a_time, dir, format!("mj{tag}"), iox_prefix))
}

fn venv() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv")
}

/// gymnasium-robotics' Panda MJCF and meshes in the project's virtualenv.
fn franka_assets() -> Option<PathBuf> {
    std::fs::read_dir(venv().join("lib"))
        .ok()?
        .find_map(|entry| {
            let dir = entry
                .ok()?
                .path()
                .join("site-packages/gymnasium_robotics/envs/assets/kitchen_franka/franka_assets");
            dir.is_dir().then_some(dir)
        })
}

/// `skillspring-mujoco` for `robot`, two arms at [`STARTS`], at log level info, with its
/// statistics in `dir/mujoco-stats.json`, and `extra`.
fn start_mujoco(
    dir: &Path,
    robot: &str,
    iox_prefix: &str,
    watchdog: u64,
    extra: &[&str],
) -> Process {
    let assets = franka_assets().expect("checked by mujoco_available");
    let stats = dir.join("mujoco-stats.json");
    let starts: Vec<String> = STARTS.iter().map(|s| csv(s)).collect();
    let watchdog = watchdog.to_string();
    let mut args = vec![
        "--robot",
        robot,
        "--iox-prefix",
        iox_prefix,
        "--effectors",
        "2",
        "--start",
        &starts[0],
        "--start",
        &starts[1],
        "--watchdog",
        &watchdog,
        "--stats",
        stats.to_str().unwrap(),
        "--franka-assets",
        assets.to_str().unwrap(),
    ];
    args.extend(extra);
    Process::spawn_logging(MUJOCO, &args, &dir.join("mujoco.log"), "info")
}

fn csv(v: &[f64]) -> String {
    v.iter().map(f64::to_string).collect::<Vec<_>>().join(",")
}

/// The skill of `effector`'s reproducer: its own reach.
fn reach_skill(effector: usize) -> String {
    format!("reach{effector}")
}

/// The reproducer of `effector`, running its reach from [`STARTS`] (a fixed frame) as soon as
/// its model comes from `endpoint` (`--autostart`).
fn start_reproducer(
    dir: &Path,
    robot: &str,
    iox_prefix: &str,
    effector: usize,
    endpoint: &str,
) -> Process {
    let start = format!("start=fixed:{}", csv(&STARTS[effector]));
    let skill = reach_skill(effector);
    let effector_arg = effector.to_string();
    let args = [
        "--robot",
        robot,
        "--skill",
        &skill,
        "--effector",
        &effector_arg,
        "--iox-prefix",
        iox_prefix,
        "--connect",
        endpoint,
        "--frame",
        &start,
        "--autostart",
    ];
    Process::spawn_logging(
        "skillspring-reproducer",
        &args,
        &dir.join(format!("reproducer{effector}.log")),
        "info",
    )
}

/// The reach's length in time (s).
const REACH_SECONDS: f64 = 2.0;

/// Version 1 of `skill`: a time-driven straight reach, 3-D, in one frame `start` (bound at the
/// hand's start): the attractor goes from the frame's origin to `delta` on a minimum-jerk
/// profile in [`REACH_SECONDS`] (a peak speed of 1.875 |delta| / 2 s), one component every
/// 0.1 s with a time spread of 0.06 s (neighbours blend smoothly) and tight in space; kp 100.
/// Built rather than trained: the synthetic reach demos span 0.6-1 m, more than an arm's
/// workspace, and a model of them halved wanders at up to 1 m/s (`skill reproduce`).
fn reach_model(skill: &str, delta: [f64; 3]) -> ModelMessage {
    let (kp, time_var, space_var, spacing) = (100.0, 0.06f64.powi(2), 1e-5, 0.1);
    let steps = (REACH_SECONDS / spacing).round() as usize;
    let centres: Vec<(f64, [f64; 3])> = (0..=steps)
        .map(|k| {
            let t = k as f64 * spacing;
            let r = t / REACH_SECONDS;
            let s = 10.0 * r.powi(3) - 15.0 * r.powi(4) + 6.0 * r.powi(5);
            (t, delta.map(|d| s * d))
        })
        .collect();
    let file = time_model("start", &centres, time_var, space_var, kp, REACH_SECONDS);
    skillspring_model::model::TrainedModel::from_file(&file).expect("the built model is valid");
    model_message(skill, 1, &file)
}

/// The first state after `after` from which effector `e` is held and slower than
/// [`REST_SPEED`] for [`REST_FOR`] on: at rest (a hand that turns back passes that speed
/// for a moment only). Waits for it up to `timeout`, or panics.
async fn rest(
    log: &StateLog,
    e: usize,
    after: u64,
    timeout: Duration,
    joint: &mut Process,
) -> RobotState {
    let deadline = Instant::now() + timeout;
    let span = REST_FOR.as_nanos() as u64;
    loop {
        let states = log.all();
        let end = states.last().map_or(0, |s| s.timestamp_ns);
        let mut run_start: Option<&RobotState> = None;
        for s in states.iter().filter(|s| s.seq > after) {
            if !held(s, e) || speed(s, e) >= REST_SPEED {
                run_start = None;
                continue;
            }
            let first = *run_start.get_or_insert(s);
            if s.timestamp_ns >= first.timestamp_ns + span {
                return *first;
            }
        }
        if let Some(status) = joint.exited() {
            panic!(
                "hand {e} at rest: {} exited ({status})\n{}",
                joint.name,
                joint.log_tail()
            );
        }
        assert!(
            Instant::now() < deadline,
            "hand {e} not at rest within {timeout:?} (states up to {end} ns): {:?}",
            states.last()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn speed(s: &RobotState, e: usize) -> f64 {
    distance(&s.effectors[e].velocity, &[0.0; 3])
}

fn held(s: &RobotState, e: usize) -> bool {
    s.flags & state_held(e) != 0
}

fn position(s: &RobotState, e: usize) -> [f64; 3] {
    s.effectors[e].position
}

/// The states among `states` in which effector `e` is held although its reproducer had
/// answered in time: a command answering one of the `watchdog` states before the held one, but
/// the last (`n - watchdog ..= n - 2` for held state `n`), sent before state `n - 1` was
/// published (so before the period of `n` read its board). A hold with no such command is the
/// reproducer's own late answers (the watchdog at work); one with it is the joint side's.
fn holds_despite_answers(
    states: &[&RobotState],
    answers: &[Answer],
    e: usize,
    watchdog: u64,
) -> Vec<u64> {
    let mut unexplained = Vec::new();
    for pair in states.windows(2) {
        let (before, s) = (pair[0], pair[1]);
        if !held(s, e) {
            continue;
        }
        let window = s.seq.saturating_sub(watchdog)..=s.seq.saturating_sub(2);
        let in_time = answers
            .iter()
            .any(|a| window.contains(&a.state_seq) && a.sent_ns < before.timestamp_ns);
        if in_time {
            unexplained.push(s.seq);
        }
    }
    unexplained
}

/// Writes `states` to `dir/states.csv` (seq, time, flags, each hand's position and velocity),
/// for a look at a failure: the directory stays when a test fails.
fn write_states(dir: &Path, states: &[RobotState]) {
    let mut out = String::from("seq,t_ns,flags,x0,y0,z0,vx0,vy0,vz0,x1,y1,z1,vx1,vy1,vz1\n");
    for s in states {
        let e = &s.effectors;
        let hands: Vec<String> = e[..2]
            .iter()
            .flat_map(|h| h.position.iter().chain(&h.velocity))
            .map(|v| format!("{v:.6}"))
            .collect();
        out += &format!(
            "{},{},{},{}\n",
            s.seq,
            s.timestamp_ns,
            s.flags,
            hands.join(",")
        );
    }
    std::fs::write(dir.join("states.csv"), out).expect("states.csv");
}

/// The exit statistics `skillspring-mujoco` wrote to `--stats`.
fn read_stats(dir: &Path) -> serde_json::Value {
    let path = dir.join("mujoco-stats.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("stats JSON")
}

/// The figures of the exit statistics a reader of these tests wants to see.
fn print_stats(stats: &serde_json::Value) {
    let keys = [
        "periods",
        "held_periods",
        "hold_entries",
        "missed_commands",
        "skipped_periods",
        "commands_received",
        "rejected_commands",
        "limited_periods",
    ];
    let figures: Vec<String> = keys.iter().map(|k| format!("{k} {}", stats[k])).collect();
    println!("mujoco statistics: {}", figures.join(", "));
    for key in ["arms", "effectors", "per_arm"] {
        if !stats[key].is_null() {
            println!("mujoco statistics, {key}: {}", stats[key]);
        }
    }
}

/// Test 1 and 2: two arms, each driven by its own reproducer; the right arm's reproducer is
/// SIGKILLed while its hand moves at [`KILL_SPEED`] or more. `drift` bounds how far the held
/// hand may move from where it came to rest over the 2 s that follow.
async fn kill_while_moving(tag: &str, extra: &[&str], drift: f64) {
    let Some((_one_at_a_time, dir, robot, iox_prefix)) = place(tag).await else {
        return;
    };
    let test_start = Instant::now();
    let keys = Keys::new("skill").unwrap();
    let (killed_arm, other_arm) = (0, 1);

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let session = listening_session(&endpoint).await;
    let mut queryables = Vec::new();
    for e in 0..2 {
        let delta: [f64; 3] = std::array::from_fn(|i| GOALS[e][i] - STARTS[e][i]);
        let model = reach_model(&reach_skill(e), delta);
        queryables.push(serve_model(&session, &keys, &model).await);
    }

    // The default watchdog of 3 states: the hold within 3 periods is the contract's.
    let mut joint = start_mujoco(&dir, &robot, &iox_prefix, HOLD_PERIODS, extra);
    let log = StateLog::with_boards(&iox_prefix, &robot, 2);
    let first = log
        .until_alive("a first state", Duration::from_secs(60), &mut joint, |_| {
            true
        })
        .await;
    println!(
        "first state {:?} after the start: hands at {:?} and {:?}",
        test_start.elapsed(),
        position(&first, 0),
        position(&first, 1)
    );
    for (e, start) in STARTS.iter().enumerate() {
        let d = distance(&position(&first, e), start);
        assert!(
            d < 0.01,
            "hand {e} starts {d} m from its --start: {first:?}"
        );
    }
    let mut repro: Vec<Process> = (0..2)
        .map(|e| start_reproducer(&dir, &robot, &iox_prefix, e, &endpoint))
        .collect();
    // The killed arm's board, read once its reproducer is gone: the state its last command
    // answered. Opened now, while that reproducer's board is the one in use.
    let board_node = node(&iox_config(&iox_prefix));
    let board = command_board(&board_node, &robot, killed_arm).expect("the command board");
    let reader = board.reader_builder().create().expect("a board reader");
    let entries = command_entries(&reader).expect("the command entries");

    let driven = log
        .until_alive(
            "both arms driven",
            Duration::from_secs(20),
            &mut joint,
            |s| !held(s, 0) && !held(s, 1),
        )
        .await;
    println!("both arms driven from state {}", driven.seq);
    let fast = log
        .until_alive(
            "the right hand moves fast enough to be killed",
            Duration::from_secs(5),
            &mut joint,
            |s| !held(s, killed_arm) && speed(s, killed_arm) >= KILL_SPEED,
        )
        .await;
    let kill_ns = monotonic_ns();
    repro[killed_arm].kill();
    let last = newest_command(&entries);
    println!(
        "killed reproducer {killed_arm} {:.1} ms after state {} (hand at {:.3} m/s); its last \
         command answered state {}",
        (kill_ns.saturating_sub(fast.timestamp_ns)) as f64 * 1e-6,
        fast.seq,
        speed(&fast, killed_arm),
        last.state_seq
    );
    assert!(
        last.sent_ns > 0,
        "no command on the killed arm's board: {last:?}"
    );

    // Observe until the killed hand has rested 2 s and the other one reached its goal.
    let observed = Instant::now();
    let rest = rest(&log, killed_arm, last.state_seq, T, &mut joint).await;
    let rested_2s = rest.timestamp_ns + 2_000_000_000;
    log.until_alive("2 s of rest", T, &mut joint, |s| {
        s.timestamp_ns >= rested_2s
    })
    .await;
    let goal = GOALS[other_arm];
    log.until_alive("the other arm reaches its goal", T, &mut joint, |s| {
        distance(&position(s, other_arm), &goal) < 0.03 && speed(s, other_arm) < 0.02
    })
    .await;
    println!("observed {:?} after the kill", observed.elapsed());
    let states = log.all();
    let answers = log.answers(other_arm);
    drop(log);
    write_states(&dir, &states);
    println!("states in {}", dir.join("states.csv").display());

    // The hold: the first state with the arm's bit after the last command's state.
    let after: Vec<&RobotState> = states.iter().filter(|s| s.seq > last.state_seq).collect();
    let first_held = after
        .iter()
        .position(|s| held(s, killed_arm))
        .expect("the killed arm is held");
    let hold = after[first_held];
    let gap_before = first_held == 0 || after[first_held - 1].seq + 1 != hold.seq;
    // The last command drives the period after its state (state_seq + 1); periods after that
    // without a command until the hold's state.
    let periods = hold.seq - last.state_seq - 1;
    let since_kill = after
        .iter()
        .filter(|s| s.timestamp_ns > kill_ns && s.seq < hold.seq)
        .count();
    println!(
        "held in state {} = last answered state {} + {}: {periods} periods after the one the last \
         command drove{}; {since_kill} states after the kill instant, {:.1} ms after it",
        hold.seq,
        last.state_seq,
        hold.seq - last.state_seq,
        if gap_before {
            " (states missed by the test's subscriber just before: an upper bound)"
        } else {
            ""
        },
        hold.timestamp_ns.saturating_sub(kill_ns) as f64 * 1e-6
    );
    assert!(
        periods <= HOLD_PERIODS,
        "held {periods} periods after the last command's (bound {HOLD_PERIODS}): {hold:?}"
    );
    let unheld_after = after[first_held..]
        .iter()
        .filter(|s| !held(s, killed_arm))
        .count();
    assert_eq!(
        unheld_after, 0,
        "the killed arm was driven again after its hold"
    );

    // Its speed and place at the kill: the last state measured before it.
    let at_kill = *states
        .iter()
        .rev()
        .find(|s| s.timestamp_ns <= kill_ns)
        .expect("a state before the kill");
    let kill_pos = position(&at_kill, killed_arm);
    println!(
        "at the kill (state {}): hand at {kill_pos:?}, {:.3} m/s",
        at_kill.seq,
        speed(&at_kill, killed_arm)
    );
    assert!(
        speed(&at_kill, killed_arm) >= SPEED_AT_KILL,
        "the hand moved at only {} m/s at the kill",
        speed(&at_kill, killed_arm)
    );

    // At rest, near where it was killed, and still there 2 s later.
    let rest_pos = position(&rest, killed_arm);
    let stop_distance = distance(&rest_pos, &kill_pos);
    let resting: Vec<&RobotState> = states
        .iter()
        .filter(|s| s.seq >= rest.seq && s.timestamp_ns <= rested_2s)
        .collect();
    let moved = resting
        .iter()
        .map(|s| distance(&position(s, killed_arm), &rest_pos))
        .fold(0.0f64, f64::max);
    let seq_span = resting.last().unwrap().seq - rest.seq;
    println!(
        "at rest in state {} ({:.1} ms after the hold), {:.1} mm from the kill's place; over the \
         next 2 s ({} states caught of {seq_span}) it moved at most {:.2} mm from there (bound \
         {:.0} mm)",
        rest.seq,
        rest.timestamp_ns.saturating_sub(hold.timestamp_ns) as f64 * 1e-6,
        1e3 * stop_distance,
        resting.len(),
        1e3 * moved,
        1e3 * drift
    );
    assert!(
        stop_distance < 0.05,
        "came to rest {stop_distance} m from where it was killed"
    );
    assert!(
        seq_span >= 1000 && resting.len() as u64 > seq_span / 2,
        "too few states over the 2 s of rest: {} caught, seq span {seq_span}",
        resting.len()
    );
    assert!(
        moved < drift,
        "moved {moved} m while held (bound {drift} m)"
    );

    // The other arm ran on: never held from the kill on (a reproducer's first commands may
    // come late: holds before the kill are counted apart), moving, and at its goal at the end.
    let first_driven = states
        .iter()
        .position(|s| !held(s, other_arm))
        .expect("the other arm driven");
    let after_kill: Vec<&RobotState> = states.iter().filter(|s| s.timestamp_ns > kill_ns).collect();
    let held_before = states[first_driven..]
        .iter()
        .filter(|s| s.timestamp_ns <= kill_ns && held(s, other_arm))
        .count();
    let other_held: Vec<String> = after_kill
        .iter()
        .filter(|s| held(s, other_arm))
        .map(|s| {
            format!(
                "{} (+{} ms)",
                s.seq,
                s.timestamp_ns.saturating_sub(kill_ns) / 1_000_000
            )
        })
        .collect();
    let unexplained = holds_despite_answers(&after_kill, &answers, other_arm, HOLD_PERIODS);
    let travelled: f64 = after_kill
        .windows(2)
        .map(|w| distance(&position(w[0], other_arm), &position(w[1], other_arm)))
        .sum();
    let end = states.last().unwrap();
    let peak = after_kill
        .iter()
        .map(|s| speed(s, other_arm))
        .fold(0.0f64, f64::max);
    println!(
        "other arm: held in {} of {} states caught after the kill {other_held:?} (in {held_before} \
         between its first command and the kill), {} of them with its reproducer's answers in \
         time ({} of its commands seen); {:.1} mm travelled after the kill (peak {peak:.3} \
         m/s), ends {:.1} mm from its goal",
        other_held.len(),
        after_kill.len(),
        unexplained.len(),
        answers.len(),
        1e3 * travelled,
        1e3 * distance(&position(end, other_arm), &goal)
    );
    // Held by the joint side while its reproducer answered in time: the kill's doing (a hold
    // after late answers is the watchdog's, which a busy 2-core host brings now and then).
    assert!(
        unexplained.is_empty(),
        "the other arm was held in states {unexplained:?} although its commands came in time"
    );
    assert!(
        travelled > 0.05,
        "the other arm moved only {travelled} m after the kill"
    );

    assert!(
        joint.terminates_cleanly(T),
        "{MUJOCO} stops cleanly\n{}",
        joint.log_tail()
    );
    assert!(
        repro[other_arm].terminates_cleanly(T),
        "the other reproducer stops cleanly\n{}",
        repro[other_arm].log_tail()
    );
    print_stats(&read_stats(&dir));
    drop(queryables);
    session.close().await.unwrap();
    println!("{tag} took {:?}", test_start.elapsed());
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reproducer_killed_while_its_hand_moves_holds_that_arm_while_the_other_runs_on() {
    kill_while_moving("kill", &[], 0.01).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_an_unmodelled_half_kilo_payload_the_killed_arms_hold_keeps_its_hand_within_2_cm() {
    // On the killed arm: the other one, whose controller has no integral action, would sag
    // short of its goal under a mass it does not know (42 mm, beyond the 30 its check allows).
    let payload = ["--payload", "0.5", "--payload-effector", "0"];
    kill_while_moving("payload", &payload, 0.02).await;
}

/// What the test's command writer saw and did, for the NaN test.
struct Driven {
    /// The state the first NaN command answered.
    first_nan_state: u64,
    nan_commands: u64,
    /// The last state answered.
    last_state: u64,
}

/// A spring-damper toward `target`: the acceleration eq. 1 would command (kp 25 1/s², kv 10
/// 1/s: critically damped).
fn spring(s: &RobotState, e: usize, target: [f64; 3]) -> [f64; 3] {
    let (x, v) = (s.effectors[e].position, s.effectors[e].velocity);
    std::array::from_fn(|i| 25.0 * (target[i] - x[i]) - 10.0 * v[i])
}

/// Acts as both arms' reproducers: answers `finite` states with springs toward each arm's
/// target, then `nan` more with a NaN acceleration on effector 0 while effector 1 goes on to a
/// second target.
fn drive_then_nan(iox_prefix: &str, robot: &str, finite: u64, nan: u64) -> Driven {
    let node = node(&iox_config(iox_prefix));
    let states = state_subscriber(&node, robot);
    let boards: Vec<_> = (0..2)
        .map(|e| command_board(&node, robot, e).expect("a command board"))
        .collect();
    // Entry first in each pair: it must be dropped before its writer.
    let ports: Vec<_> = boards
        .iter()
        .map(|board| {
            let writer = open_command_writer(board, T).expect("the board's writer");
            let entry = acquire_command_entry(board, &writer).expect("a command entry");
            (entry, writer)
        })
        .collect();
    let targets = [
        [STARTS[0][0] + 0.1, STARTS[0][1], STARTS[0][2]],
        [STARTS[1][0] + 0.1, STARTS[1][1], STARTS[1][2]],
    ];
    let second_target = [targets[1][0], targets[1][1], targets[1][2] + 0.1];
    let (mut answered, mut sent, mut first_nan_state, mut last_state) = (0, 0, 0, 0);
    let deadline = Instant::now() + Duration::from_secs(30);
    while answered < finite + nan && Instant::now() < deadline {
        let mut newest = None;
        while let Ok(Some(sample)) = states.receive() {
            newest = Some(*sample);
        }
        let Some(s) = newest else {
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        let nan_phase = answered >= finite;
        if nan_phase && first_nan_state == 0 {
            first_nan_state = s.seq;
        }
        for (e, (entry, _)) in ports.iter().enumerate() {
            let mut acceleration = match (e, nan_phase) {
                (1, true) => spring(&s, 1, second_target),
                _ => spring(&s, e, targets[e]),
            };
            if e == 0 && nan_phase {
                acceleration[0] = f64::NAN;
            }
            let mut effectors = [EffectorCommand::default(); MAX_EFFECTORS];
            effectors[e].acceleration = acceleration;
            sent += 1;
            entry.update_with_copy(Command {
                seq: sent,
                state_seq: s.seq,
                state_timestamp_ns: s.timestamp_ns,
                sent_ns: monotonic_ns(),
                effector_count: s.effector_count,
                flags: COMMAND_ACTIVE,
                effectors,
                ..Command::default()
            });
        }
        answered += 1;
        last_state = s.seq;
    }
    assert_eq!(answered, finite + nan, "the states stopped coming");
    Driven {
        first_nan_state,
        nan_commands: nan,
        last_state,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_nan_command_is_refused_counted_and_that_arm_holds_while_the_other_is_unaffected() {
    let Some((_one_at_a_time, dir, robot, iox_prefix)) = place("nan").await else {
        return;
    };
    // A watchdog of 20 states: the test writes the commands itself, and a stall of the test
    // process on a busy 2-core host must not be what holds an arm. A refused (non-finite)
    // command also drops the last good one: the arm holds at once, not after the watchdog.
    let watchdog = 20;
    let mut joint = start_mujoco(&dir, &robot, &iox_prefix, watchdog, &[]);
    let log = StateLog::with_boards(&iox_prefix, &robot, 2);
    log.until_alive("a first state", Duration::from_secs(60), &mut joint, |_| {
        true
    })
    .await;
    let (finite, nan) = (1000, 800);
    let (prefix, robot_id) = (iox_prefix.clone(), robot.to_string());
    let driven =
        tokio::task::spawn_blocking(move || drive_then_nan(&prefix, &robot_id, finite, nan))
            .await
            .expect("the command writer");
    let states = log.all();
    drop(log);
    write_states(&dir, &states);
    let seen = |from: u64, to: u64| -> Vec<&RobotState> {
        states
            .iter()
            .filter(|s| s.seq > from && s.seq <= to)
            .collect()
    };

    // Before the NaN: both arms followed their springs.
    let finite_phase = seen(0, driven.first_nan_state);
    let driven_from = finite_phase
        .iter()
        .position(|s| !held(s, 0) && !held(s, 1))
        .expect("both arms driven");
    let finite_phase = &finite_phase[driven_from..];
    let (a, b) = (finite_phase[0], *finite_phase.last().unwrap());
    let followed: Vec<f64> = (0..2)
        .map(|e| position(b, e)[0] - position(a, e)[0])
        .collect();
    let held_before = finite_phase
        .iter()
        .filter(|s| held(s, 0) || held(s, 1))
        .count();
    println!(
        "finite commands: {} states caught, hands moved {:.1} and {:.1} mm along x (target +100), \
         held in {held_before}",
        finite_phase.len(),
        1e3 * followed[0],
        1e3 * followed[1]
    );
    assert!(
        followed.iter().all(|&d| d > 0.05),
        "the arms did not follow: {followed:?}"
    );
    assert_eq!(held_before, 0, "an arm held under finite commands");

    // From the first NaN command on, effector 0 is held (at once, well within the watchdog)
    // and stays held; effector 1, driven to its second target, never is.
    let nan_phase = seen(driven.first_nan_state, driven.last_state);
    let first_held = nan_phase
        .iter()
        .position(|s| held(s, 0))
        .expect("effector 0 held after the NaN");
    let hold = nan_phase[first_held];
    let unheld_later = nan_phase[first_held..]
        .iter()
        .filter(|s| !held(s, 0))
        .count();
    let other_held = nan_phase.iter().filter(|s| held(s, 1)).count();
    let at_nan = position(nan_phase[0], 0);
    let drift = nan_phase[first_held..]
        .iter()
        .map(|s| distance(&position(s, 0), &at_nan))
        .fold(0.0f64, f64::max);
    let end = *nan_phase.last().unwrap();
    let rose = position(end, 1)[2] - position(nan_phase[0], 1)[2];
    println!(
        "NaN commands from state {}: effector 0 held from state {} (+{}, watchdog {watchdog}), \
         {unheld_later} states not held after that, {:.2} mm from its place at the first NaN at \
         most, {:.4} m/s at the end; effector 1 held in {other_held} of {} states, rose {:.1} mm \
         (target +100)",
        driven.first_nan_state,
        hold.seq,
        hold.seq - driven.first_nan_state,
        1e3 * drift,
        speed(end, 0),
        nan_phase.len(),
        1e3 * rose
    );
    // The NaN answering state n is read in the period after n (n + 1 published) if the test
    // wrote it in time; 5 leaves the test's writer 3 periods late, and a hold only by the
    // watchdog (n + 20) fails.
    assert!(
        hold.seq <= driven.first_nan_state + 5,
        "effector 0 held only at state {} (first NaN answered {})",
        hold.seq,
        driven.first_nan_state
    );
    assert_eq!(
        unheld_later, 0,
        "effector 0 driven again while its commands were NaN"
    );
    assert!(
        states.iter().all(|s| s.effectors[..2].iter().all(|e| e
            .position
            .iter()
            .chain(&e.velocity)
            .all(|x| x.is_finite()))),
        "a non-finite state"
    );
    assert!(drift < 0.02, "effector 0 moved {drift} m while held");
    assert!(speed(end, 0) < 0.01, "effector 0 not at rest: {end:?}");
    assert_eq!(other_held, 0, "effector 1 was held");
    assert!(
        rose > 0.05,
        "effector 1 did not follow its commands: {rose} m"
    );

    assert!(
        joint.terminates_cleanly(T),
        "{MUJOCO} stops cleanly\n{}",
        joint.log_tail()
    );
    let stats = read_stats(&dir);
    print_stats(&stats);
    let rejected = stats["rejected_commands"]
        .as_u64()
        .expect("rejected_commands");
    println!(
        "rejected_commands {rejected} of {} NaN commands written",
        driven.nan_commands
    );
    assert!(
        rejected >= 1 && rejected <= driven.nan_commands,
        "rejected_commands {rejected} ({} NaN commands): {stats}",
        driven.nan_commands
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The hold check can fail: a hold after the reproducer's answers came in time is blamed on the
/// joint side, one after late answers (or none seen) on the watchdog.
#[test]
fn a_hold_is_the_joint_sides_only_when_the_answers_came_in_time() {
    let state = |seq: u64, t_ms: u64, flags: u32| RobotState {
        seq,
        timestamp_ns: t_ms * 1_000_000,
        flags,
        ..RobotState::default()
    };
    let held1 = STATE_HOLDING | state_held(1);
    let states = [state(9, 9, 0), state(10, 10, held1)];
    let states: Vec<&RobotState> = states.iter().collect();
    let answer = |state_seq: u64, sent_ms: u64| Answer {
        effector: 1,
        state_seq,
        sent_ns: sent_ms * 1_000_000 + 500_000,
    };
    // Answers to states 7 and 8 sent by 8.5 ms: state 10's period had them.
    assert_eq!(
        holds_despite_answers(&states, &[answer(7, 7), answer(8, 8)], 1, 3),
        vec![10]
    );
    // The answer to 8 came only after state 9 was published, the one to 6 is too old.
    assert!(holds_despite_answers(&states, &[answer(6, 6), answer(8, 9)], 1, 3).is_empty());
    assert!(holds_despite_answers(&states, &[], 1, 3).is_empty());
}

/// The push query of the arms (joint-sim's queryable, in the same process code): truncated,
/// oversized, NaN and random payloads are refused with an error reply, and the queryable still
/// answers a good push, which moves the held hand.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_push_queries_are_refused_and_a_good_push_still_moves_a_hand() {
    let Some((_one_at_a_time, dir, robot, iox_prefix)) = place("push").await else {
        return;
    };
    let hub_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let hub = listening_session(&hub_endpoint).await;
    let mut joint = start_mujoco(
        &dir,
        &robot,
        &iox_prefix,
        3,
        &["--connect", &hub_endpoint, "--prefix", "mjt"],
    );
    let log = StateLog::start(&iox_prefix, &robot);
    let first = log
        .until_alive("a first state", Duration::from_secs(60), &mut joint, |_| {
            true
        })
        .await;
    let key = format!("mjt/joint/{robot}/push");
    let good = br#"{"effector": 1, "force": [0, 0, -40], "duration": 0.2}"#.to_vec();
    let mut rng = skillspring_model::rng::Rng::seed(24);
    let random: Vec<u8> = (0..300).map(|_| (rng.uniform() * 256.0) as u8).collect();
    let hostile: Vec<(&str, Vec<u8>)> = vec![
        ("truncated", good[..good.len() / 2].to_vec()),
        ("oversized", [good.clone(), vec![b' '; 5000]].concat()),
        (
            "NaN",
            br#"{"effector": 1, "force": [NaN, 0, 0], "duration": 0.2}"#.to_vec(),
        ),
        (
            "huge",
            br#"{"effector": 1, "force": [1e308, 0, 0], "duration": 1e308}"#.to_vec(),
        ),
        ("random", random),
        ("empty", Vec::new()),
    ];
    for (what, body) in hostile {
        let (ok, reply) = ask_json(&hub, &key, &body, T).await;
        println!("{what} push: {reply}");
        assert!(!ok && reply["ok"] == false, "{what}: {reply}");
    }
    assert!(joint.exited().is_none(), "{}", joint.log_tail());
    let at = position(&first, 1);
    let (ok, reply) = ask_json(&hub, &key, &good, T).await;
    assert!(ok, "{reply}");
    let moved = log
        .until_alive("the pushed hand moves", T, &mut joint, |s| {
            position(s, 1)[2] < at[2] - 0.0005
        })
        .await;
    println!(
        "the good push moved the held left hand down: {:.1} mm at the first state past 0.5 mm",
        1e3 * (at[2] - position(&moved, 1)[2])
    );
    drop(log);
    let status = joint.terminate(T);
    assert!(status.expect("exits on SIGTERM").success());
    assert!(read_stats(&dir)["pushes"].as_u64() >= Some(1));
}
