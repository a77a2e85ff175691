//! Faults across the three processes, each started from `target/release` on loopback with an
//! iceoryx2 prefix of its own test:
//!
//! - Link loss: the trainer is SIGKILLed while the reproducer runs its model. The reproducer's
//!   loop runs on (the joint side never holds, ticks go on, the model version stays), a newer
//!   model is trained meanwhile on the same store by a trainer the reproducer cannot reach, and
//!   once a trainer serves that store on the original endpoint again the reproducer runs the
//!   newer version within 2 s of the trainer's first answer (the link is retried at least
//!   every second, `link::Endpoints`, and the reproducer asks for the model as soon as the
//!   trainer's liveliness token appears, and every 2 s).
//! - An attractor that jumps 1 m (a hand-built time-driven model) run by the real reproducer
//!   against a joint-sim with a small acceleration limit: the command is clamped, counted and
//!   flagged, and the effector's acceleration (from consecutive states' velocities) never
//!   exceeds the limit.
//!
//! Frames are bound `fixed:` (never `stream`), so no frame pose is ever sent.

use std::path::Path;
use std::time::{Duration, Instant};

use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, decode_payload};
use skillspring_proto::shm::*;
use skillspring_proto::wire::*;
use skillspring_proto::TrainingSettings;
use skillspring_test_support::models::{jump_model, model_message};
use skillspring_test_support::session::{
    client, control_request, listening_session, serial, serve_model,
};
use skillspring_test_support::shm::{holding, StateLog};
use skillspring_test_support::trainer::*;
use skillspring_test_support::*;

const T: Duration = Duration::from_secs(10);
/// The joint side's period (its default, 1 kHz).
const DT: f64 = 1e-3;
/// How soon after the link's return a model trained during the outage must run.
const LINK_RETURN_BOUND: Duration = Duration::from_secs(2);

/// One control query to the reproducer of `robot`.
async fn control(
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    command: ControlCommand,
) -> Result<ReproducerStatus, skillspring_proto::link::LinkError> {
    let request = control_request(command, 1.0, "");
    skillspring_test_support::session::control(
        session,
        keys,
        robot,
        &request,
        Duration::from_secs(2),
    )
    .await
}

/// Polls the reproducer's status until `pred` holds, or panics after `timeout`.
async fn status_until(
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    what: &str,
    timeout: Duration,
    repro: &Process,
    pred: impl Fn(&ReproducerStatus) -> bool,
) -> ReproducerStatus {
    let deadline = Instant::now() + timeout;
    loop {
        let st = control(session, keys, robot, ControlCommand::Status).await;
        if let Ok(st) = &st {
            if pred(st) {
                return st.clone();
            }
        }
        assert!(
            Instant::now() < deadline,
            "{what}: not within {timeout:?}; last status {st:?}\n--- reproducer\n{}",
            repro.log_tail()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// joint-sim for `robot` at log level info, at the origin, with a watchdog of 20 periods and
/// its statistics in `dir/joint-stats.json`, and `extra`.
fn start_joint_sim(dir: &Path, robot: &str, iox_prefix: &str, extra: &[&str]) -> Process {
    let stats = dir.join("joint-stats.json");
    let mut args = vec![
        "--robot",
        robot,
        "--iox-prefix",
        iox_prefix,
        "--start",
        "0,0,0",
        "--watchdog",
        "20",
        "--stats",
        stats.to_str().unwrap(),
    ];
    args.extend(extra);
    Process::spawn_logging(
        "skillspring-joint-sim",
        &args,
        &dir.join("joint.log"),
        "info",
    )
}

/// The reproducer of `robot` at log level info, running `skill` as soon as it can
/// (`--autostart`), with its links and frames in `extra`.
fn start_reproducer(
    dir: &Path,
    robot: &str,
    skill: &str,
    iox_prefix: &str,
    extra: &[&str],
) -> Process {
    let mut args = vec![
        "--robot",
        robot,
        "--skill",
        skill,
        "--iox-prefix",
        iox_prefix,
    ];
    args.extend(extra);
    args.push("--autostart");
    Process::spawn_logging(
        "skillspring-reproducer",
        &args,
        &dir.join("reproducer.log"),
        "info",
    )
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Adds the reach demos (3-D; frames start, goal, distractor) to `skill`.
async fn add_reach_demos(session: &zenoh::Session, keys: &Keys, skill: &str) {
    let demos = reach_demos(&ReachTask {
        dim: 3,
        demos: 4,
        samples: 100,
        ..ReachTask::default()
    });
    add_demos(session, keys, skill, &demos, T)
        .await
        .expect("the demos are added");
}

/// Trains `skill` with K components and waits (bounded) for the model of `version`.
async fn train_version(
    session: &zenoh::Session,
    keys: &Keys,
    skill: &str,
    components: usize,
    version: u64,
) -> Duration {
    let begun = Instant::now();
    let _: TrainAccepted = ask(
        session,
        &keys.train(skill),
        "",
        Some(&TrainRequest {
            settings: TrainingSettings::with_components(components),
        }),
        T,
    )
    .await
    .expect("the training is accepted");
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match ask_empty::<ModelMessage>(session, &keys.model(skill), "").await {
            Ok(m) if m.version == version => return begun.elapsed(),
            Ok(m) => assert!(
                m.version < version,
                "model version {} where {version} was expected",
                m.version
            ),
            Err(_) => {}
        }
        assert!(Instant::now() < deadline, "no model version {version}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits until a trainer on `endpoint` answers a query over a fresh session of its own (which
/// knows no other peer, so it does not help the robot side find the trainer). Returns the
/// session and the moment of the first answer.
async fn first_answer(endpoint: &str, keys: &Keys, timeout: Duration) -> (zenoh::Session, Instant) {
    let session = client(endpoint).await;
    let deadline = Instant::now() + timeout;
    loop {
        match ask::<DemoList, DemoList>(
            &session,
            &keys.demo_list("reach"),
            "",
            None,
            Duration::from_millis(300),
        )
        .await
        {
            Ok(_) | Err(skillspring_proto::link::LinkError::Service { .. }) => {
                return (session, Instant::now())
            }
            Err(e) => {
                assert!(
                    Instant::now() < deadline,
                    "the trainer on {endpoint} did not answer within {timeout:?}: {e}"
                );
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn link_loss_the_loop_runs_on_and_a_model_made_meanwhile_runs_when_the_link_returns() {
    let _one_at_a_time = serial().await;
    let test_start = Instant::now();
    let dir = temp_dir("faults-link");
    let data = dir.join("data");
    let keys = Keys::new("skill").unwrap();
    let (robot, skill) = ("faultarm", "reach");
    let iox_prefix = format!("sklflt{}l_", std::process::id());

    // The trainer, and v1 trained through it.
    let trainer_port = free_port();
    let mut trainer = Trainer::start(trainer_port, &data, &[]);
    let train_session = client(&trainer.endpoint).await;
    wait_until_serving(&train_session, &keys, T).await;
    add_reach_demos(&train_session, &keys, skill).await;
    let took = train_version(&train_session, &keys, skill, 3, 1).await;
    println!("v1 trained in {took:?}");
    train_session.close().await.unwrap();

    // The robot side. The test's own session listens and the reproducer connects to it and to
    // the trainer: control queries do not go through the trainer. joint-sim has no zenoh; its
    // watchdog is 20 periods (a reproducer stalled 20 ms holds it) so that a busy 2-core host
    // does not make it hold for scheduling alone.
    let ctl_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let ctl = listening_session(&ctl_endpoint).await;
    let mut joint = start_joint_sim(&dir, robot, &iox_prefix, &[]);
    let states = StateLog::start(&iox_prefix, robot);
    // Its connection to the trainer is retried at least every second once lost
    // (`link::Endpoints`), and a returning trainer's liveliness token triggers a model query.
    let trainer_link = trainer.endpoint.clone();
    let mut repro = start_reproducer(
        &dir,
        robot,
        skill,
        &iox_prefix,
        &[
            "--connect",
            &trainer_link,
            "--connect",
            &ctl_endpoint,
            "--frame",
            "start=fixed:0,0,0",
            "--frame",
            "goal=fixed:0.3,0.2,0.1",
            "--frame",
            "distractor=fixed:-0.3,0.3,0",
        ],
    );
    let st = status_until(&ctl, &keys, robot, "v1 runs", T, &repro, |s| {
        s.model_version == 1 && s.running
    })
    .await;
    println!("v1 running: {st:?}");
    states
        .until("commands arrive", T, |s| !holding(s) && s.seq > 10)
        .await;

    // Kill the trainer. While it is gone the loop runs on v1: sampled every 100 ms, the status
    // keeps v1 and running with ticks increasing, and the joint side never holds.
    let states_before = states.len();
    trainer.kill();
    let killed = Instant::now();
    let mut samples = vec![control(&ctl, &keys, robot, ControlCommand::Status)
        .await
        .expect("the reproducer answers with the trainer gone")];
    let check_outage = |samples: &mut Vec<ReproducerStatus>, st: ReproducerStatus| {
        let last = samples.last().unwrap();
        assert_eq!(st.model_version, 1, "{st:?}");
        assert!(st.running, "{st:?}");
        assert!(st.ticks > last.ticks, "ticks stalled: {last:?} then {st:?}");
        samples.push(st);
    };
    // A moment of outage before anything else happens (longer than the 2 s model poll).
    while killed.elapsed() < Duration::from_millis(2500) {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let st = control(&ctl, &keys, robot, ControlCommand::Status)
            .await
            .expect("the reproducer answers with the trainer gone");
        check_outage(&mut samples, st);
    }

    // v2, made while the link is down: a trainer on the same store on another port, which
    // neither the robot side nor the test's control session knows (its client session is a
    // mesh of two).
    let mut other = Trainer::start(free_port(), &data, &[]);
    let other_session = client(&other.endpoint).await;
    wait_until_serving(&other_session, &keys, T).await;
    let demos: DemoList = ask_empty(&other_session, &keys.demo_list(skill), "")
        .await
        .expect("the store's demos are served by the second trainer");
    assert_eq!(demos.demos.len(), 4, "{demos:?}");
    let took = train_version(&other_session, &keys, skill, 4, 2).await;
    println!("v2 trained on the unreachable trainer in {took:?}");
    other_session.close().await.unwrap();
    assert!(
        other.terminate(T).is_some_and(|s| s.success()),
        "the second trainer stops cleanly\n{}",
        other.log_text()
    );
    let st = control(&ctl, &keys, robot, ControlCommand::Status)
        .await
        .expect("the reproducer answers with the trainer gone");
    check_outage(&mut samples, st);
    let outage = killed.elapsed();
    let outage_states = states.since(states_before);
    let held = outage_states.iter().filter(|s| holding(s)).count();
    assert!(
        outage_states.len() > 1000,
        "only {} states caught in {outage:?}",
        outage_states.len()
    );
    assert_eq!(
        held,
        0,
        "the joint side held in {held} of {} states caught during the outage",
        outage_states.len()
    );
    let (first, last) = (samples.first().unwrap(), samples.last().unwrap());
    println!(
        "outage {outage:?}: {} status samples, v{} running throughout, reproducer ticks {} -> {} \
         (+{}), {} joint states caught, none holding",
        samples.len(),
        last.model_version,
        first.ticks,
        last.ticks,
        last.ticks - first.ticks,
        outage_states.len()
    );

    // The link returns: a trainer on that store on the original port. From its first answer
    // (to a fresh session of the test's) the reproducer runs v2 within 2 s.
    let spawned = Instant::now();
    let _trainer = Trainer::start(trainer_port, &data, &[]);
    let (probe, answered) = first_answer(&format!("tcp/127.0.0.1:{trainer_port}"), &keys, T).await;
    let st = status_until(
        &ctl,
        &keys,
        robot,
        "v2 runs after the link returns",
        Duration::from_secs(10),
        &repro,
        |s| s.model_version == 2,
    )
    .await;
    let running_v2 = Instant::now();
    let delay = running_v2 - answered;
    println!(
        "restarted trainer answered {:?} after its spawn; v2 running {delay:?} after that \
         ({:?} after the spawn): {st:?}",
        answered - spawned,
        running_v2 - spawned
    );
    assert!(st.running, "{st:?}");
    // The reproducer's link is back within its 1 s retry of the trainer's listening, and the
    // trainer's liveliness token then triggers a model query (the 2 s poll is the fallback).
    let bound = LINK_RETURN_BOUND;
    println!("v2 ran {delay:?} after the restarted trainer answered (bound {bound:?})");
    assert!(
        delay <= bound,
        "v2 ran only {delay:?} after the restarted trainer answered (bound {bound:?})\n--- reproducer\n{}",
        repro.log_tail()
    );
    probe.close().await.unwrap();

    // The robot still moves on v2, and nothing was refused or failed in the loop.
    let after = states.len();
    states
        .until("commands keep arriving on v2", T, |s| !holding(s))
        .await;
    assert!(states.since(after).iter().all(|s| !holding(s)));
    assert!(repro.exited().is_none(), "the reproducer is up");
    // joint-sim first, so that its statistics cover only periods the reproducer answered.
    assert!(joint.terminates_cleanly(T), "joint-sim stops cleanly");
    assert!(
        repro.terminates_cleanly(T),
        "the reproducer stops cleanly\n{}",
        repro.log_tail()
    );
    let log = std::fs::read_to_string(&repro.log).unwrap_or_default();
    assert_eq!(logged_count(&log, "tick_errors"), Some(0), "{log}");
    assert_eq!(logged_count(&log, "refused_models"), Some(0), "{log}");
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("joint-stats.json")).expect("joint-sim's stats"),
    )
    .expect("stats JSON");
    println!(
        "joint-sim: periods {} held_periods {} hold_entries {} missed_commands {}",
        stats["periods"], stats["held_periods"], stats["hold_entries"], stats["missed_commands"]
    );
    // It held only before the first command: no watchdog hold was entered over the whole run,
    // the outage and the model swap included.
    assert_eq!(stats["hold_entries"], 0, "{stats}");
    drop(states);
    ctl.close().await.unwrap();
    println!("link-loss test took {:?}", test_start.elapsed());
    let _ = std::fs::remove_dir_all(&dir);
}

/// [`jump_model`] in frame `base` as version 1 of `skill`, checked valid first.
fn jump_model_message(skill: &str, jump: f64) -> ModelMessage {
    let file = jump_model("base", jump);
    skillspring_model::model::TrainedModel::from_file(&file)
        .expect("the hand-built model is valid");
    model_message(skill, 1, &file)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_attractor_jump_through_a_model_is_clamped_counted_and_flagged_by_joint_sim() {
    let _one_at_a_time = serial().await;
    let test_start = Instant::now();
    let dir = temp_dir("faults-jump");
    let keys = Keys::new("skill").unwrap();
    let (robot, skill) = ("jumparm", "jump");
    let iox_prefix = format!("sklflt{}j_", std::process::id());
    let (jump, max_acc) = (1.0, 5.0);

    // No trainer: the test's session serves the model (queryable, the reproducer's latest-model
    // poll) and the reproducer connects to it.
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let session = listening_session(&endpoint).await;
    let model = jump_model_message(skill, jump);
    let queryable = serve_model(&session, &keys, &model).await;
    let telemetry = session
        .declare_subscriber(keys.telemetry(robot))
        .with(zenoh::handlers::FifoChannel::new(4096))
        .await
        .unwrap();

    let joint_stats = dir.join("joint-stats.json");
    let max_acc_arg = max_acc.to_string();
    let mut joint = start_joint_sim(
        &dir,
        robot,
        &iox_prefix,
        // Out of the way: only the acceleration limit is at stake.
        &["--max-acceleration", &max_acc_arg, "--max-velocity", "10"],
    );
    let states = StateLog::start(&iox_prefix, robot);
    let mut repro = start_reproducer(
        &dir,
        robot,
        skill,
        &iox_prefix,
        &["--connect", &endpoint, "--frame", "base=fixed:0,0,0"],
    );
    let st = status_until(
        &session,
        &keys,
        robot,
        "the jump model runs",
        T,
        &repro,
        |s| s.model_version == 1 && s.running,
    )
    .await;
    println!("running: {st:?}");
    let from = states.len();

    // It gets there: near the jumped-to attractor, at rest.
    let settled = states
        .until("settles at the jumped-to attractor", T, |s| {
            let e = &s.effectors[0];
            !holding(s)
                && norm(&[e.position[0] - jump, e.position[1], e.position[2]]) < 0.01
                && norm(&e.velocity) < 0.01
        })
        .await;
    println!(
        "settled at {:?} (state {})",
        settled.effectors[0].position, settled.seq
    );
    let seen = states.since(from);

    // The attractor did jump through the model: telemetry (100 Hz) shows it go from the origin
    // to `jump` in a few samples.
    let mut attractor = Vec::new();
    while let Ok(Some(sample)) = telemetry.try_recv() {
        if let Ok(t) =
            decode_payload::<ReproducerTelemetry>(Some(sample.encoding()), Some(sample.payload()))
        {
            attractor.push((t.t, t.attractor[0]));
        }
    }
    let biggest_step = attractor
        .windows(2)
        .map(|w| (w[1].1 - w[0].1).abs())
        .fold(0.0f64, f64::max);
    let before = attractor
        .iter()
        .filter(|(t, _)| *t < 0.4)
        .map(|a| a.1.abs());
    let after = attractor.iter().filter(|(t, _)| *t > 0.6).map(|a| a.1);
    let (before_max, after_min) = (
        before.fold(0.0f64, f64::max),
        after.fold(f64::INFINITY, f64::min),
    );
    println!(
        "telemetry: {} samples, attractor x below {before_max:.2e} before t = 0.4 s, at least \
         {after_min:.4} after t = 0.6 s, largest step between samples {biggest_step:.3} m",
        attractor.len()
    );
    assert!(
        attractor.len() > 50 && before_max < 0.01 && (after_min - jump).abs() < 0.01,
        "the attractor did not jump as built: {attractor:?}"
    );
    assert!(biggest_step > 0.2, "no jump in telemetry: {biggest_step}");

    // The effector's acceleration, from states one period apart: never above the limit. `seq`
    // counts states, not periods: a deadline joint-sim wakes too late for is skipped, held
    // (`a = -D v`) and publishes nothing, so consecutive states can be two periods apart with
    // the hold's deceleration added to the clamped command's. Semi-implicit Euler tells them
    // apart exactly: over one period the position moves by the new velocity times dt.
    let (mut checked, mut peak, mut limited_seen, mut skipped) = (0, 0.0f64, 0, 0);
    let mut worst: Option<(RobotState, RobotState)> = None;
    for pair in seen.windows(2) {
        let (s1, s2) = (&pair[0], &pair[1]);
        if s2.flags & STATE_LIMITED != 0 {
            limited_seen += 1;
        }
        if s2.seq != s1.seq + 1 || holding(s2) {
            continue;
        }
        let (e1, e2) = (&s1.effectors[0], &s2.effectors[0]);
        let one_period =
            (0..3).all(|i| (e2.position[i] - e1.position[i] - e2.velocity[i] * DT).abs() < 1e-12);
        if !one_period {
            skipped += 1;
            continue;
        }
        let dv: Vec<f64> = (0..3)
            .map(|i| s2.effectors[0].velocity[i] - s1.effectors[0].velocity[i])
            .collect();
        let a = norm(&dv) / DT;
        checked += 1;
        if a > peak {
            peak = a;
            worst = Some((*s1, *s2));
        }
    }
    let flagged_states = seen.iter().filter(|s| s.flags & STATE_LIMITED != 0).count();
    println!(
        "{} states caught, {checked} consecutive pairs checked ({skipped} more a skipped \
         period apart): peak acceleration {peak:.6} m/s^2 (limit {max_acc}), {flagged_states} \
         states flagged STATE_LIMITED",
        seen.len()
    );
    assert!(
        checked > 500,
        "only {checked} consecutive pairs of {}",
        seen.len()
    );
    assert!(
        peak <= max_acc * (1.0 + 1e-9),
        "acceleration {peak} m/s^2 over the limit {max_acc}: {worst:?}"
    );
    assert!(
        peak > 0.99 * max_acc,
        "the limit was never reached ({peak} m/s^2): no clamp to check"
    );
    assert!(flagged_states > 50, "{flagged_states} states flagged");
    assert!(limited_seen > 0);

    // Exit statistics: clamped periods counted, by the acceleration limit.
    assert!(
        repro.terminates_cleanly(T),
        "the reproducer stops cleanly\n{}",
        repro.log_tail()
    );
    assert!(
        joint.terminates_cleanly(T),
        "joint-sim stops cleanly\n{}",
        joint.log_tail()
    );
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&joint_stats).expect("joint-sim's stats"))
            .expect("stats JSON");
    println!(
        "joint-sim: limited_periods {} limited_acceleration {} limited_velocity {} \
         limited_workspace {} rejected_commands {} skipped_periods {}",
        stats["limited_periods"],
        stats["limited_acceleration"],
        stats["limited_velocity"],
        stats["limited_workspace"],
        stats["rejected_commands"],
        stats["skipped_periods"]
    );
    let limited = stats["limited_periods"].as_u64().unwrap_or(0);
    assert!(
        limited >= flagged_states as u64 && limited > 50,
        "limited_periods {limited}, {flagged_states} flagged states caught: {stats}"
    );
    assert!(stats["limited_acceleration"].as_u64() > Some(50), "{stats}");
    assert_eq!(stats["limited_velocity"], 0, "{stats}");
    assert_eq!(stats["limited_workspace"], 0, "{stats}");
    assert_eq!(stats["rejected_commands"], 0, "{stats}");
    let log = std::fs::read_to_string(&repro.log).unwrap_or_default();
    assert_eq!(logged_count(&log, "tick_errors"), Some(0), "{log}");
    drop(states);
    drop(queryable);
    session.close().await.unwrap();
    println!("jump test took {:?}", test_start.elapsed());
    let _ = std::fs::remove_dir_all(&dir);
}
