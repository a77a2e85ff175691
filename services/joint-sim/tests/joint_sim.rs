//! The joint simulator as a separate process, driven over iceoryx2 by the test acting as the
//! reproducer (and over zenoh for pushes). Timing is never asserted: bounds are in states
//! (sequence numbers) or generous; measured timings are in the statistics.

mod support;

use std::time::{Duration, Instant};

use skillspring_proto::shm::{
    command_board, command_entries, monotonic_ns, state_held, RobotState, STATE_HOLDING,
    STATE_LIMITED,
};
use skillspring_test_support::session::listening_session;
use skillspring_test_support::shm::holding;
use skillspring_test_support::{binary, free_port, remote_train_args, Process};
use support::*;

const WAIT: Duration = Duration::from_secs(10);

#[test]
fn without_commands_it_publishes_at_about_1_khz_and_holds() {
    let (prefix, robot, dir) = per_test("rate");
    let peer = Peer::new(&prefix, &robot, true);
    let _sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &["--start", "0.1,-0.2,0.3"],
    );
    let first = peer
        .wait_for(WAIT, |_| true)
        .expect("a first state within 10 s");
    let started = Instant::now();
    std::thread::sleep(Duration::from_millis(300));
    let last = peer.latest().expect("states keep coming");
    let published = last.seq - first.seq;
    let elapsed = started.elapsed();
    // 300 expected; half the rate still passes on a busy two-core machine.
    assert!(
        published > 150,
        "{published} states in {elapsed:?} (first {}, last {})",
        first.seq,
        last.seq
    );
    assert!(last.seq >= 3 && holding(&last), "{last:?}");
    assert_eq!(last.effector_count, 1);
    let e = last.effectors[0];
    assert_eq!(e.position, [0.1, -0.2, 0.3]);
    assert_eq!(e.velocity, [0.0; 3]);
    assert_eq!(e.orientation, [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn it_follows_commanded_accelerations_then_holds_when_they_stop() {
    let (prefix, robot, dir) = per_test("follow");
    let peer = Peer::reproducer(&prefix, &robot, true, WAIT);
    // A watchdog of 100 periods: a stall of the test process (a busy two-core machine) must
    // not make the joint side hold while the test checks the integration.
    let watchdog = 100;
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &["--watchdog", &watchdog.to_string()],
    );
    peer.wait_for(WAIT, |_| true).expect("a first state");

    let a = 2.0;
    let seen = peer.reproduce_for(Duration::from_millis(600), [a, 0.0, 0.0]);
    let commanded: Vec<&RobotState> = seen.iter().filter(|s| !holding(s)).collect();
    // Every period integrates v += a dt: between two commanded states close together the
    // velocity grew by exactly their sequence gap's worth of periods, or less if the joint side
    // skipped deadlines in between (it holds those, never integrating the command over them).
    let (mut checked, mut dv, mut dt_wall) = (0, 0.0, 0.0);
    for pair in commanded.windows(2) {
        let (s1, s2) = (pair[0], pair[1]);
        if s2.seq - s1.seq > watchdog / 2 {
            continue;
        }
        let periods = (s2.effectors[0].velocity[0] - s1.effectors[0].velocity[0]) / (a * DT);
        let gap = (s2.seq - s1.seq) as f64;
        assert!(
            periods < gap + 1e-6,
            "{periods} periods of acceleration between states {} and {}",
            s1.seq,
            s2.seq
        );
        assert_eq!(s2.effectors[0].velocity[1], 0.0);
        assert_eq!(s2.flags & STATE_LIMITED, 0, "2 m/s^2 is within the limits");
        if (periods - gap).abs() > 1e-6 {
            continue;
        }
        checked += s2.seq - s1.seq;
        dv += s2.effectors[0].velocity[0] - s1.effectors[0].velocity[0];
        dt_wall += (s2.timestamp_ns - s1.timestamp_ns) as f64 * 1e-9;
    }
    assert!(
        checked > 100,
        "only {checked} periods checked ({} commanded states of {} seen)",
        commanded.len(),
        seen.len()
    );
    // Against the wall clock: dv = a t over the checked stretches, within 10 % + 10 ms.
    assert!(
        (dv - a * dt_wall).abs() < 0.1 * a * dt_wall + a * 0.01,
        "dv {dv} over {dt_wall} s at {a} m/s^2"
    );

    // Stop answering: the watchdog holds after `watchdog` unanswered states...
    let last_answered = seen.last().expect("states were seen").seq;
    let held = peer
        .wait_for(WAIT, holding)
        .expect("holding after the commands stopped");
    assert!(
        held.seq <= last_answered + watchdog + 1,
        "held only at state {} after the last answer to state {last_answered}",
        held.seq
    );
    // ...and decelerates: a = -D v, so v shrinks by at least (1 - D dt) every period.
    let v_hold = held.effectors[0].velocity[0];
    assert!(v_hold > 0.1, "{held:?}");
    let later = peer
        .wait_for(WAIT, |s| s.seq >= held.seq + 300)
        .expect("states after the hold");
    let bound = v_hold * (1.0 - 20.0 * DT).powi((later.seq - held.seq) as i32);
    let v_later = later.effectors[0].velocity[0];
    assert!(
        v_later >= 0.0 && v_later <= bound * (1.0 + 1e-9),
        "v {v_later} after {} held periods from {v_hold}",
        later.seq - held.seq
    );
    assert!(holding(&later));

    let stats = stats_at_exit(&mut sim, WAIT);
    assert!(stats["hold_entries"].as_u64() >= Some(1), "{stats}");
    assert!(stats["commands_received"].as_u64() > Some(50), "{stats}");
    assert_eq!(stats["rejected_commands"], 0, "{stats}");
}

/// A wrist script in `dir` turning effector 0 a quarter turn about z by t = 0.4 s, and that
/// turn's quaternion components (z and w, both 1/sqrt(2)).
fn quarter_turn_script(dir: &std::path::Path) -> (std::path::PathBuf, f64) {
    let half = std::f64::consts::FRAC_1_SQRT_2;
    let script = dir.join("wrist.json");
    std::fs::write(
        &script,
        format!(r#"[{{"t": 0.4, "effector": 0, "orientation": [0, 0, {half}, {half}]}}]"#),
    )
    .unwrap();
    (script, half)
}

/// `--wrist-clock drive`: the keyframes count from the first period a command drives the
/// effector (the skill's start), the wrist held at its orientation until then.
#[test]
fn on_the_drive_clock_a_wrist_turns_only_from_its_effectors_first_command() {
    let (prefix, robot, dir) = per_test("wristdrive");
    let (script, half) = quarter_turn_script(&dir);
    let peer = Peer::reproducer(&prefix, &robot, true, WAIT);
    let _sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &[
            "--wrist",
            script.to_str().unwrap(),
            "--wrist-clock",
            "drive",
            "--watchdog",
            "100",
        ],
    );
    // 0.6 s without commands: past the keyframe's t on the loop's clock, still unturned.
    let idle = peer.wait_for(WAIT, |s| s.seq >= 600).expect("state 600");
    assert_eq!(
        idle.effectors[0].orientation,
        [0.0, 0.0, 0.0, 1.0],
        "{idle:?}"
    );
    // Driven for 0.2 s (gently): about half way, never past the quarter turn.
    let seen = peer.reproduce_for(Duration::from_millis(200), [0.01, 0.0, 0.0]);
    let driven: Vec<&RobotState> = seen.iter().filter(|s| !holding(s)).collect();
    let last = driven.last().expect("driven states");
    let q = last.effectors[0].orientation;
    let angle = 2.0 * q[2].atan2(q[3]);
    assert!(
        angle > 0.1 && angle < std::f64::consts::FRAC_PI_2 - 0.1,
        "{angle} rad after {} driven states: {last:?}",
        driven.len()
    );
    // And on to the quarter turn once 0.4 s have passed since the first command.
    peer.reproduce_for(Duration::from_millis(400), [0.0; 3]);
    let turned = peer.wait_for(WAIT, |_| true).expect("a state");
    let q = turned.effectors[0].orientation;
    assert!(
        (q[2] - half).abs() < 1e-9 && (q[3] - half).abs() < 1e-9,
        "{turned:?}"
    );
}

/// Two arms: two reproducers, each writing its own effector's command board, drive one robot
/// in the same periods, each its own effector only; when one stops, its arm alone is held.
#[test]
fn two_reproducers_each_drive_their_own_effector_and_one_that_stops_holds_only_its_arm() {
    let (prefix, robot, dir) = per_test("twoarms");
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &["--effectors", "2", "--watchdog", "100"],
    );
    // One thread per arm (iceoryx2 ports stay on the thread that made them).
    let arm = |effector: usize, run: Duration, a: [f64; 3]| {
        let (prefix, robot) = (prefix.clone(), robot.clone());
        std::thread::spawn(move || {
            let mut peer = Peer::new(&prefix, &robot, true);
            peer.effector = effector;
            peer.open_commands(WAIT)
                .expect("the effector's command board");
            peer.listen();
            peer.wait_for(WAIT, |_| true).expect("a first state");
            peer.reproduce_for(run, a)
        })
    };
    // Along x for effector 0's reproducer, y for effector 1's: each entry of the other's
    // command (`Peer::answer` fills both) must be ignored.
    let left = arm(1, Duration::from_millis(700), [0.0, 1.0, 0.0]);
    let right = arm(0, Duration::from_millis(1600), [0.5, 0.0, 0.0]);
    let seen = right.join().expect("the right arm");
    left.join().expect("the left arm");

    let both = |s: &&RobotState| s.flags & STATE_HOLDING == 0;
    let driven: Vec<&RobotState> = seen.iter().filter(both).collect();
    assert!(
        driven.len() > 100,
        "{} states with both arms driven",
        driven.len()
    );
    for s in &driven {
        let (e0, e1) = (&s.effectors[0], &s.effectors[1]);
        assert_eq!((e0.velocity[1], e1.velocity[0]), (0.0, 0.0), "{s:?}");
    }
    let last = driven.last().unwrap();
    assert!(last.effectors[0].velocity[0] > 0.1, "{last:?}");
    assert!(last.effectors[1].velocity[1] > 0.1, "{last:?}");
    // After the left arm's reproducer stopped: its arm held and decelerating, the right one
    // still driven, in the same states.
    let alone: Vec<&RobotState> = seen
        .iter()
        .filter(|s| s.seq > last.seq && s.flags & state_held(1) != 0)
        .collect();
    assert!(
        alone.len() > 200,
        "{} states with the left arm held",
        alone.len()
    );
    for s in &alone {
        assert_eq!(
            s.flags & state_held(0),
            0,
            "the right arm is still driven: {s:?}"
        );
        assert!(s.flags & STATE_HOLDING != 0, "{s:?}");
    }
    let (a, b) = (alone[0], alone.last().unwrap());
    assert!(
        b.effectors[1].velocity[1] < 0.5 * a.effectors[1].velocity[1],
        "{a:?} {b:?}"
    );
    assert!(
        b.effectors[0].velocity[0] > a.effectors[0].velocity[0],
        "{a:?} {b:?}"
    );

    let stats = stats_at_exit(&mut sim, WAIT);
    assert_no_failures(&stats);
    assert!(stats["commands_received"].as_u64() > Some(400), "{stats}");
}

/// The wrists: each effector's orientation in the state is its --orientation, turned through
/// the --wrist keyframes (slerp between them) and held at the last.
#[test]
fn the_wrists_start_at_their_orientation_and_turn_through_the_scripts_keyframes() {
    let (prefix, robot, dir) = per_test("wrist");
    // Effector 0: a quarter turn about z by t = 0.4 s; effector 1 held at half a turn.
    let (script, half) = quarter_turn_script(&dir);
    let peer = Peer::new(&prefix, &robot, true);
    let _sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &[
            "--effectors",
            "2",
            "--orientation",
            "0,0,0,1",
            "--orientation",
            "0,0,1,0",
            "--wrist",
            script.to_str().unwrap(),
        ],
    );
    let close = |q: [f64; 4], p: [f64; 4]| q.iter().zip(p).all(|(a, b)| (a - b).abs() < 1e-9);
    let first = peer.wait_for(WAIT, |_| true).expect("a first state");
    // An eighth of a turn at most by the first state seen (within 0.2 s of the start).
    let z = first.effectors[0].orientation[2];
    assert!((0.0..0.39).contains(&z), "{first:?}");
    let turning = peer.wait_for(WAIT, |s| s.seq == 200).expect("state 200");
    // State 200 is 0.2 s in, half way: an eighth of a turn about z (a quarter turn in 0.4 s,
    // the angle linear in time), or a little more if the loop skipped deadlines (they count in
    // time, not in states): up to 20 of them here.
    let q = turning.effectors[0].orientation;
    let angle = 2.0 * q[2].atan2(q[3]);
    let rate = std::f64::consts::FRAC_PI_2 / 0.4;
    assert!(
        q[0] == 0.0 && q[1] == 0.0 && (0.2 * rate - 1e-9..0.22 * rate).contains(&angle),
        "{turning:?}"
    );
    let turned = peer.wait_for(WAIT, |s| s.seq >= 600).expect("state 600");
    assert!(
        close(turned.effectors[0].orientation, [0.0, 0.0, half, half]),
        "{turned:?}"
    );
    for s in [&first, &turning, &turned] {
        assert_eq!(s.effectors[1].orientation, [0.0, 0.0, 1.0, 0.0], "{s:?}");
    }
    // A bad script is refused at start, naming the entry.
    std::fs::write(
        &script,
        r#"[{"t": 1, "effector": 0, "orientation": [0, 0, 0, 3]}]"#,
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_skillspring-joint-sim"))
        .args(["--iox-prefix", &prefix, "--robot", "refused", "--wrist"])
        .arg(&script)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("entry 0") && stderr.contains("norm"),
        "{stderr}"
    );
}

#[test]
fn an_attractor_jump_is_clamped_to_the_limits_counted_and_flagged() {
    let (prefix, robot, dir) = per_test("limits");
    let peer = Peer::reproducer(&prefix, &robot, true, WAIT);
    // Limits small enough to reach all three within 0.8 s: 10 m/s^2, 1 m/s, a wall at x = 0.5.
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &[
            "--watchdog",
            "100",
            "--max-acceleration",
            "10",
            "--max-velocity",
            "1",
            "--workspace-max",
            "0.5,2,2",
        ],
    );
    peer.wait_for(WAIT, |_| true).expect("a first state");
    // The attractor jumped 5 m away at K^P = 100: 500 m/s^2 asked along +x.
    let seen = peer.reproduce_for(Duration::from_millis(800), [500.0, 0.0, 0.0]);
    let commanded: Vec<&RobotState> = seen.iter().filter(|s| !holding(s)).collect();
    assert!(
        commanded.len() > 100,
        "{} commanded states",
        commanded.len()
    );
    let mut top_speed = 0.0f64;
    for pair in commanded.windows(2) {
        let (s1, s2) = (pair[0], pair[1]);
        let gap = (s2.seq - s1.seq) as f64;
        let dv = s2.effectors[0].velocity[0] - s1.effectors[0].velocity[0];
        assert!(
            dv <= 10.0 * DT * gap + 1e-9,
            "dv {dv} over {gap} periods: {s2:?}"
        );
        assert!(s2.effectors[0].velocity[0] <= 1.0 + 1e-9, "{s2:?}");
        assert!(s2.effectors[0].position[0] <= 0.5 + 1e-9, "{s2:?}");
        top_speed = top_speed.max(s2.effectors[0].velocity[0]);
    }
    assert!(
        top_speed > 0.99,
        "never reached the velocity limit: {top_speed}"
    );
    let limited = commanded
        .iter()
        .filter(|s| s.flags & STATE_LIMITED != 0)
        .count();
    assert!(
        limited * 10 > commanded.len() * 9,
        "{limited} of {} flagged",
        commanded.len()
    );
    // It stopped at the wall.
    let last = commanded.last().unwrap();
    assert!(last.effectors[0].position[0] > 0.49, "{last:?}");

    let stats = stats_at_exit(&mut sim, WAIT);
    for key in [
        "limited_periods",
        "limited_acceleration",
        "limited_velocity",
        "limited_workspace",
    ] {
        assert!(stats[key].as_u64() > Some(20), "{key}: {stats}");
    }
    assert!(
        stats["limited_periods"].as_u64() >= Some(limited as u64),
        "{stats}"
    );
    assert_eq!(stats["rejected_commands"], 0, "{stats}");
    let log = sim.log_text();
    assert!(log.contains("limited_periods="), "{log}");
}

#[test]
fn a_scripted_push_moves_a_holding_effector_and_stats_appear_on_sigterm() {
    let (prefix, robot, dir) = per_test("script");
    let script = dir.join("pushes.json");
    std::fs::write(
        &script,
        r#"[{"t": 0.2, "effector": 1, "force": [0, 4, 0], "duration": 0.05}]"#,
    )
    .unwrap();
    let stats_path = dir.join("stats.json");
    let peer = Peer::new(&prefix, &robot, true);
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &[
            "--effectors",
            "2",
            "--start",
            "0,0,0",
            "--start",
            "1,0,0",
            "--mass",
            "2",
            "--script",
            script.to_str().unwrap(),
            "--stats",
            stats_path.to_str().unwrap(),
        ],
    );
    // While holding, the pulse drives v towards F / (m D) = 0.1 m/s (50 ms time constant).
    let pushed = peer
        .wait_for(WAIT, |s| s.effectors[1].velocity[1] > 0.03)
        .expect("the scripted push moves effector 1");
    assert!(holding(&pushed));
    assert_eq!(pushed.effectors[0].velocity, [0.0; 3]);
    // The impulse 0.2 N s on 2 kg gives 0.1 m/s, of which holding takes some back on the way.
    let moved = peer
        .wait_for(WAIT, |s| s.effectors[1].position[1] > 0.002)
        .expect("effector 1 moves");
    assert_eq!(moved.effectors[1].position[0], 1.0);
    assert!(moved.effectors[1].velocity[1] < 0.1);

    let printed = stats_at_exit(&mut sim, WAIT);
    let text = std::fs::read_to_string(&stats_path).expect("the stats file");
    let stats: serde_json::Value = serde_json::from_str(&text).expect("stats JSON");
    assert_eq!(stats, printed, "the stats file and the stats on stdout");
    assert_eq!(stats["pushes"], 1);
    assert_eq!(stats["hold_entries"], 0);
    assert_eq!(stats["held_periods"], stats["periods"]);
    assert_eq!(stats["missed_commands"], stats["periods"]);
    // No reproducer ever attached: none of those misses is one after attach.
    assert_eq!(stats["missed_after_attach"], 0);
    assert_eq!(stats["periods_after_attach"], 0);
    assert!(stats["periods"].as_u64() > Some(200), "{stats}");
    let y = stats["effectors"][1]["position"][1].as_f64().unwrap();
    // It coasts at most F T / (m D) + the displacement during the pulse: 5 mm + 2.5 mm.
    assert!(y > 0.002 && y < 0.0075, "{stats}");
    assert_eq!(
        stats["effectors"][0]["position"],
        serde_json::json!([0.0, 0.0, 0.0])
    );
    for key in ["late_wakeups", "worst_lateness_us", "skipped_periods"] {
        assert!(stats.get(key).is_some(), "{key} missing: {stats}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_push_query_over_zenoh_moves_the_effector_and_bad_ones_are_refused() {
    // As on a robot host: a hub peer (the trainer's role, here a session of the test's own)
    // that the joint side only connects to, and the asking peer, also connected to the hub
    // only. Peers do not forward queries, so this works because the joint side listens too.
    let (prefix, robot, dir) = per_test("zpush");
    let hub_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let hub = listening_session(&hub_endpoint).await;
    let peer = Peer::new(&prefix, &robot, true);
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &["--connect", &hub_endpoint, "--prefix", "zt"],
    );
    peer.wait_for(WAIT, |_| true).expect("a first state");
    let session = skillspring_proto::link::Endpoints {
        mode: Some("peer".into()),
        connect: vec![hub_endpoint.clone()],
        ..Default::default()
    }
    .open()
    .await
    .expect("a zenoh session");
    let key = format!("zt/joint/{robot}/push");

    let ask = |body: String| {
        let (session, key) = (session.clone(), key.clone());
        async move {
            let deadline = Instant::now() + WAIT;
            loop {
                let replies = session
                    .get(&key)
                    .payload(body.clone())
                    .timeout(Duration::from_secs(2))
                    .await
                    .expect("a query");
                if let Ok(reply) = replies.recv_async().await {
                    let (ok, bytes) = match reply.result() {
                        Ok(sample) => (true, sample.payload().to_bytes().to_vec()),
                        Err(err) => (false, err.payload().to_bytes().to_vec()),
                    };
                    let json: serde_json::Value = serde_json::from_slice(&bytes).expect("JSON");
                    return (ok, json);
                }
                // The session may still be connecting.
                assert!(Instant::now() < deadline, "no reply on {key}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };

    let (ok, reply) = ask(r#"{"effector": 3, "force": [1, 0, 0], "duration": 0.1}"#.into()).await;
    assert!(!ok, "{reply}");
    assert_eq!(reply["ok"], false);
    assert_eq!(reply["code"], "BadRequest");
    assert!(
        reply["error"].as_str().unwrap().contains("effector 3"),
        "{reply}"
    );
    let (ok, reply) = ask(r#"not json"#.into()).await;
    assert!(!ok && reply["error"].as_str().is_some(), "{reply}");
    // Truncated, a force beyond f64 (not a number JSON can carry) and one beyond the limit, a
    // negative duration, and random bytes (seeded): each a BadRequest.
    let valid = r#"{"effector": 0, "force": [0, 0, -3], "duration": 0.05}"#;
    let random = skillspring_model::rng::Rng::seed(0x9E37_79B9_7F4A_7C15).bytes(300);
    for hostile in [
        valid[..valid.len() - 9].to_string(),
        valid.replace("-3", "1e999"),
        valid.replace("-3", "1e300"),
        valid.replace("0.05", "-1"),
        String::from_utf8_lossy(&random).into_owned(),
    ] {
        let (ok, reply) = ask(hostile.clone()).await;
        assert!(!ok, "{hostile}: {reply}");
        assert_eq!(reply["code"], "BadRequest", "{hostile}: {reply}");
    }
    // A valid push padded past 4 KiB is refused on its size, unread.
    let oversized = format!(
        "{}{}",
        r#"{"effector": 0, "force": [0, 0, -3], "duration": 0.05}"#,
        " ".repeat(5000)
    );
    let (ok, reply) = ask(oversized).await;
    assert!(!ok, "{reply}");
    assert_eq!(reply["code"], "TooLarge", "{reply}");
    assert!(
        reply["error"]
            .as_str()
            .unwrap()
            .contains("limit of 4096 bytes"),
        "{reply}"
    );

    // The queryable still answers.
    let (ok, reply) = ask(r#"{"effector": 0, "force": [0, 0, -3], "duration": 0.05}"#.into()).await;
    assert!(ok, "{reply}");
    assert_eq!(reply["ok"], true);
    let pushed = peer
        .wait_for(WAIT, |s| s.effectors[0].position[2] < -0.001)
        .expect("the push moves the effector down");
    assert!(holding(&pushed));
    // The refusals are summed up at exit.
    let status = sim.terminate(WAIT);
    assert!(status.expect("exits on SIGTERM").success());
    let log = sim.log_text();
    assert!(log.contains("refused_oversized=1"), "{log}");
    session.close().await.unwrap();
    hub.close().await.unwrap();
}

#[test]
fn a_reproducer_killed_twice_is_replaced_by_a_third_one() {
    // A reproducer killed while writing leaves the command blackboard's writer port taken and
    // its entry claimed. The peers here do no dead-node cleanup of their own and claim slot 0
    // without releasing anything (as a writer that does not follow `acquire_command_entry`):
    // the joint side's sweep frees the port, its monitor releases the dead claim, and the next
    // writer gets slot 0 on the same board, once per killed reproducer.
    let (prefix, robot, dir) = per_test("reattach");
    let watcher = Peer::new(&prefix, &robot, false);
    let mut sim = joint_sim(&prefix, &robot, dir.join("sim.log"), &[]);
    watcher.wait_for(WAIT, |_| true).expect("a first state");

    for round in 0..3 {
        let spawned = monotonic_ns();
        let mut reproducer = spawn_reproducer(
            &prefix,
            &robot,
            &dir.join(format!("reproducer-{round}.log")),
        );
        watcher
            .wait_for(Duration::from_secs(20), |s| {
                !holding(s) && s.timestamp_ns > spawned
            })
            .unwrap_or_else(|| {
                panic!(
                    "round {round}: the joint side never followed the reproducer\n{}",
                    sim.log_text()
                )
            });
        reproducer.kill();
        let killed = monotonic_ns();
        watcher
            .wait_for(WAIT, |s| holding(s) && s.timestamp_ns > killed)
            .unwrap_or_else(|| panic!("round {round}: no hold after the reproducer died"));
    }
    let log = sim.log_text();
    assert!(
        log.contains("removed the resources of dead iceoryx2 nodes (a peer died)"),
        "{log}"
    );
    assert!(
        log.contains("released the command entries killed reproducers still claimed"),
        "{log}"
    );
    // Dead subscribers and listeners did not disturb publishing.
    let stats = stats_at_exit(&mut sim, WAIT);
    assert!(stats["hold_entries"].as_u64() >= Some(3), "{stats}");
    // The board was never replaced: the claims were released.
    assert_no_failures(&stats);
    watcher.remove_dead_nodes();
}

#[test]
fn fifty_sigkilled_reproducers_are_each_followed_and_each_takes_slot_0_back() {
    // The real reproducer, SIGKILLed and restarted 50 times against one joint-sim: each one
    // removes its predecessor's node, releases the entry claim it left (iceoryx2 0.10 keeps
    // it), writes slot 0 of the same board, drives the robot (a model from a real trainer,
    // fixed frames, --autostart: the joint side is not holding) and is held once it is killed.
    // No board is ever replaced.
    const ROUNDS: usize = 50;
    let (prefix, robot, dir) = per_test("restarts");
    let bin = binary("skillspring-reproducer");
    // A trainer on loopback with a model of a synthetic reach skill (start and goal frames).
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _trainer = Process::start(
        "skillspring-trainer",
        std::process::Command::new(binary("skillspring-trainer"))
            .args(["--listen", &endpoint, "--data-dir"])
            .arg(dir.join("trainer-data"))
            .stdout(std::process::Stdio::null()),
        &dir.join("trainer.log"),
    );
    let skill = |args: &[&str]| {
        std::process::Command::new(binary("skill"))
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    let demos = dir.join("reach.json");
    let demos = demos.to_str().unwrap();
    assert!(skill(&[
        "synth",
        "--dim",
        "3",
        "--no-distractor",
        "-o",
        demos
    ]));
    let added = (0..50).any(|_| {
        let ok = skill(&[
            "demo",
            "add",
            "--skill",
            "reach",
            demos,
            "--connect",
            &endpoint,
            "--timeout",
            "1",
        ]);
        if !ok {
            std::thread::sleep(Duration::from_millis(100));
        }
        ok
    });
    assert!(added, "the trainer takes no demos");
    assert!(
        skill(&remote_train_args("reach", "4", &endpoint)),
        "training failed"
    );

    let watcher = Peer::new(&prefix, &robot, false);
    let mut sim = joint_sim(&prefix, &robot, dir.join("sim.log"), &["--start", "0,0,0"]);
    watcher.wait_for(WAIT, |_| true).expect("a first state");

    let begun = Instant::now();
    let (mut follow_ms, mut hold_ms) = (Vec::new(), Vec::new());
    for round in 0..ROUNDS {
        let log = dir.join(format!("reproducer-{round}.log"));
        let spawned = (Instant::now(), monotonic_ns());
        let mut reproducer = Process::start(
            "skillspring-reproducer",
            std::process::Command::new(&bin)
                .args([
                    "--robot",
                    &robot,
                    "--skill",
                    "reach",
                    "--iox-prefix",
                    &prefix,
                ])
                .args([
                    "--connect",
                    &endpoint,
                    "--listen",
                    "tcp/127.0.0.1:0",
                    "--autostart",
                ])
                .args([
                    "--frame",
                    "start=fixed:0,0,0",
                    "--frame",
                    "goal=fixed:0.3,0,0",
                ])
                .env("RUST_LOG", "info")
                .stdout(std::process::Stdio::null()),
            &log,
        );
        let following = watcher.wait_for(Duration::from_secs(20), |s| {
            !holding(s) && s.timestamp_ns > spawned.1
        });
        if following.is_none() {
            panic!(
                "round {round}: the joint side never followed the reproducer\n\
                 reproducer:\n{}\njoint-sim:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default(),
                sim.log_text()
            );
        }
        follow_ms.push(spawned.0.elapsed().as_secs_f64() * 1e3);
        // ...and keeps following it: still driven 50 periods on.
        let first = following.map_or(0, |s| s.seq);
        watcher
            .wait_for(WAIT, |s| !holding(s) && s.seq >= first + 50)
            .unwrap_or_else(|| panic!("round {round}: the joint side stopped following"));
        let killed = (Instant::now(), monotonic_ns());
        reproducer.kill();
        watcher
            .wait_for(WAIT, |s| holding(s) && s.timestamp_ns > killed.1)
            .unwrap_or_else(|| panic!("round {round}: no hold after the reproducer died"));
        hold_ms.push(killed.0.elapsed().as_secs_f64() * 1e3);
    }
    let total = begun.elapsed();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    println!(
        "{ROUNDS} kill/restart rounds in {:.1} s ({:.0} ms per round): followed {:.0} ms after \
         the start (mean, max {:.0}), held {:.1} ms after the kill (mean, max {:.1})",
        total.as_secs_f64(),
        total.as_secs_f64() * 1e3 / ROUNDS as f64,
        mean(&follow_ms),
        max(&follow_ms),
        mean(&hold_ms),
        max(&hold_ms)
    );

    // Every reproducer wrote slot 0: the other entries were never written.
    {
        let board = command_board(&watcher.node, &robot, 0).expect("the command board");
        let reader = board.reader_builder().create().expect("a reader");
        let entries = command_entries(&reader).expect("the entries");
        assert!(entries[0].get().sent_ns > 0);
        for (key, entry) in entries.iter().enumerate().skip(1) {
            assert_eq!(entry.get().sent_ns, 0, "slot {key} was written");
        }
    }
    let stats = stats_at_exit(&mut sim, WAIT);
    println!(
        "joint-sim: {} periods, {} missed ({} after the first reproducer attached), {} hold \
         entries, {} commands",
        stats["periods"],
        stats["missed_commands"],
        stats["missed_after_attach"],
        stats["hold_entries"],
        stats["commands_received"]
    );
    // One hold per kill, and more only if a reproducer stalled past the watchdog.
    assert!(
        stats["hold_entries"].as_u64() >= Some(ROUNDS as u64),
        "{stats}"
    );
    assert!(
        stats["commands_received"].as_u64() > Some(ROUNDS as u64),
        "{stats}"
    );
    let missed = stats["missed_commands"].as_u64().unwrap();
    let after = stats["missed_after_attach"].as_u64().unwrap();
    assert!(after > 0 && after < missed, "{stats}");
    assert!(
        stats["periods_after_attach"].as_u64() < stats["periods"].as_u64(),
        "{stats}"
    );
    assert_no_failures(&stats);
    watcher.remove_dead_nodes();
}

#[test]
fn a_killed_joint_side_restarts_and_its_states_reach_the_same_subscriber() {
    let (prefix, robot, dir) = per_test("restart");
    let watcher = Peer::new(&prefix, &robot, true);
    let mut sim = joint_sim(&prefix, &robot, dir.join("sim1.log"), &[]);
    watcher
        .wait_for(WAIT, |s| s.seq > 100)
        .expect("states from the first joint-sim");
    sim.kill();
    let sim2 = joint_sim(&prefix, &robot, dir.join("sim2.log"), &[]);
    // The sequence starts again from 0 with the new process.
    watcher
        .wait_for(Duration::from_secs(20), |s| s.seq < 50)
        .unwrap_or_else(|| {
            panic!(
                "no states from the restarted joint-sim\n{}",
                sim2.log_text()
            )
        });
    drop(sim2);
    watcher.remove_dead_nodes();
}

/// Runs this test binary again as a reproducer process (see `reproducer_process`), its
/// stderr to `log`; SIGKILLed when dropped (also when a test fails).
fn spawn_reproducer(prefix: &str, robot: &str, log: &std::path::Path) -> Process {
    Process::start(
        "reproducer_process",
        std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "reproducer_process", "--ignored", "--nocapture"])
            .env("JOINT_SIM_TEST_REPRODUCER", format!("{prefix} {robot}"))
            .stdout(std::process::Stdio::null()),
        log,
    )
}

/// Not a test by itself: the reproducer process of `a_reproducer_killed_twice...`, answering
/// every state until it is killed. Its node does no dead-node cleanup; it retries its attach to
/// the command blackboard (as a real reproducer must) until the joint side has repaired it.
#[test]
#[ignore = "run by a_reproducer_killed_twice_is_replaced_by_a_third_one"]
fn reproducer_process() {
    let Ok(spec) = std::env::var("JOINT_SIM_TEST_REPRODUCER") else {
        return;
    };
    let (prefix, robot) = spec.split_once(' ').expect("prefix robot");
    let mut peer = Peer::new(prefix, robot, false);
    peer.listen();
    peer.open_commands(Duration::from_secs(60))
        .expect("the command blackboard's writer");
    // Until killed; an orphan (its test gone) stops by itself, and none outlives two minutes.
    // SAFETY: getppid(2) cannot fail.
    let parent = unsafe { libc::getppid() };
    let begun = Instant::now();
    while unsafe { libc::getppid() } == parent && begun.elapsed() < Duration::from_secs(120) {
        peer.reproduce_for(Duration::from_millis(100), [0.0; 3]);
    }
}
