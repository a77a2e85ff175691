//! The reproducer's lifecycle against its faults, as processes on loopback: a joint-sim and a
//! reproducer of the test's own (their own iceoryx2 prefix and zenoh key prefix), the test
//! publishing models and goal poses and reading the joint side's states (iceoryx2) and the
//! reproducer's status. One test per fault: autostart without frames, a stale stream, Stop
//! across a new model, a skill switch.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use skillspring_model::synthetic::ReachTask;
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, payload, LinkError};
use skillspring_proto::shm::*;
use skillspring_proto::wire::*;
use skillspring_test_support::models::{model_message, trained_reach};
use skillspring_test_support::session::{
    control, control_request, listening_session, next_decoded, serial,
};
use skillspring_test_support::shm::{holding, iox_config, node, state_subscriber};
use skillspring_test_support::*;
use zenoh::Session;

const T: Duration = Duration::from_secs(20);
/// Where the hand starts (the fixed `start` frame) and the goal it reaches for.
const START: [f64; 3] = [0.1, -0.2, 0.3];
const GOAL: [f64; 3] = [0.6, 0.2, 0.1];

/// A reach model (frames start, goal; 3-D, time input, a 2 s motion) for `skill`.
fn reach_model(skill: &str, version: u64) -> ModelMessage {
    let task = ReachTask {
        samples: 200,
        ..ReachTask::two_frames(3, 4)
    };
    model_message(skill, version, &trained_reach(&task, 4))
}

fn pose(b: [f64; 3], captured_ns: u64) -> FramePose {
    FramePose {
        a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        b: b.to_vec(),
        captured_ns,
    }
}

/// Every state of the robot from now until the first holding one measured after `after_ns`
/// (once it is set; at most `T`), read by a thread that spins on a subscriber of its own, so
/// that none is missed.
fn spin_until_hold(
    iox_prefix: &str,
    robot: &str,
    after_ns: Arc<AtomicU64>,
) -> std::thread::JoinHandle<Vec<RobotState>> {
    let (prefix, robot) = (iox_prefix.to_string(), robot.to_string());
    let (tx, rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let node = node(&iox_config(&prefix));
        let sub = state_subscriber(&node, &robot);
        tx.send(()).unwrap();
        let (mut all, deadline) = (Vec::new(), Instant::now() + T);
        let held_after = |all: &[RobotState]| {
            let after = after_ns.load(Ordering::Relaxed);
            after != 0 && all.iter().any(|s| holding(s) && s.timestamp_ns > after)
        };
        while Instant::now() < deadline && !held_after(&all) {
            while let Ok(Some(s)) = sub.receive() {
                all.push(*s);
            }
            std::hint::spin_loop();
        }
        all
    });
    rx.recv().expect("the watcher subscribed");
    thread
}

/// A joint-sim and a reproducer for one robot, and the test's session and state subscriber.
struct Rig {
    session: Session,
    keys: Keys,
    robot: String,
    iox_prefix: String,
    states: iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>,
    last: Option<RobotState>,
    _node: Node<ipc::Service>,
    _reproducer: Process,
    _joint: Process,
    dir: std::path::PathBuf,
    /// Goal poses stream at 100 Hz while set (a task of the test's, bounded at 60 s).
    streaming: Arc<AtomicBool>,
    /// `monotonic_ns()` when the last streamed pose was captured.
    last_pose_ns: Arc<AtomicU64>,
}

impl Rig {
    async fn start(name: &str, reproducer_args: &[String]) -> Rig {
        let dir = temp_dir(name);
        let tag = format!("lc{}{name}", std::process::id());
        let (robot, iox_prefix) = ("arm".to_string(), format!("{tag}_"));
        let keys = Keys::new(&tag).unwrap();
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let session = listening_session(&endpoint).await;
        let start = format!("{},{},{}", START[0], START[1], START[2]);
        let joint = spawn_joint_sim(
            &robot,
            &iox_prefix,
            &[
                "--start",
                &start,
                // A long watchdog: the holds seen here are the reproducer's, not a busy host's.
                "--watchdog",
                "20",
            ],
            &dir.join("joint.log"),
        );
        let mut args = robot_args(
            &robot,
            &iox_prefix,
            &["--prefix", &tag, "--connect", &endpoint],
        );
        args.extend_from_slice(reproducer_args);
        // At info: the lifecycle transitions and control requests are read from the log.
        let reproducer = Process::spawn_logging(
            "skillspring-reproducer",
            &args,
            &dir.join("repro.log"),
            "info",
        );
        let node = node(&iox_config(&iox_prefix));
        let states = state_subscriber(&node, &robot);
        let rig = Rig {
            session,
            keys,
            robot,
            iox_prefix,
            states,
            last: None,
            _node: node,
            _reproducer: reproducer,
            _joint: joint,
            dir,
            streaming: Arc::new(AtomicBool::new(false)),
            last_pose_ns: Arc::new(AtomicU64::new(0)),
        };
        rig.until_status("the reproducer answers", |_| true).await;
        rig
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("repro.log")).unwrap_or_default()
    }

    /// One control query of `request` to the rig's reproducer.
    async fn ask_control(
        &self,
        request: &ReproducerControl,
        timeout: Duration,
    ) -> Result<ReproducerStatus, LinkError> {
        control(&self.session, &self.keys, &self.robot, request, timeout).await
    }

    async fn control(&self, command: ControlCommand, skill: &str) -> ReproducerStatus {
        let request = control_request(command, 1.0, skill);
        self.ask_control(&request, Duration::from_secs(2))
            .await
            .unwrap_or_else(|e| panic!("{command:?}: {e}\n{}", self.log()))
    }

    /// Polls the status until `pred` holds (or panics after `T`).
    async fn until_status(
        &self,
        what: &str,
        pred: impl Fn(&ReproducerStatus) -> bool,
    ) -> ReproducerStatus {
        let deadline = Instant::now() + T;
        let query = control_request(ControlCommand::Status, 1.0, "");
        let mut last = None;
        while Instant::now() < deadline {
            if let Ok(st) = self.ask_control(&query, Duration::from_millis(500)).await {
                if pred(&st) {
                    return st;
                }
                last = Some(st);
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        panic!("{what}: not within {T:?}; last {last:?}\n{}", self.log());
    }

    async fn publish_model(&self, msg: &ModelMessage) {
        self.session
            .put(self.keys.model(&msg.skill), payload(msg))
            .encoding(encoding::<ModelMessage>())
            .await
            .unwrap();
    }

    /// Streams `skill`'s goal at 100 Hz, each pose stamped as it is sent, while `streaming`.
    fn stream_goal(&self, skill: &str) {
        self.streaming.store(true, Ordering::Relaxed);
        let (session, key) = (self.session.clone(), self.keys.frame(skill, "goal"));
        let (streaming, last) = (Arc::clone(&self.streaming), Arc::clone(&self.last_pose_ns));
        tokio::spawn(async move {
            let begun = Instant::now();
            while begun.elapsed() < Duration::from_secs(60) {
                if streaming.load(Ordering::Relaxed) {
                    let captured = (monotonic_ns(), unix_ns());
                    let _ = session
                        .put(&key, payload(&pose(GOAL, captured.1)))
                        .encoding(encoding::<FramePose>())
                        .await;
                    last.store(captured.0, Ordering::Relaxed);
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        });
    }

    /// States received since the last call (the newest kept in `last`).
    fn drain(&mut self) -> Vec<RobotState> {
        let mut all = Vec::new();
        while let Ok(Some(s)) = self.states.receive() {
            all.push(*s);
        }
        if let Some(s) = all.last() {
            self.last = Some(*s);
        }
        all
    }

    /// The states of the next `span` (read every millisecond: the subscriber's buffer is
    /// small).
    async fn collect(&mut self, span: Duration) -> Vec<RobotState> {
        let (mut all, end) = (Vec::new(), Instant::now() + span);
        while Instant::now() < end {
            all.extend(self.drain());
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        all
    }

    /// Waits for a state for which `pred` holds; returns it.
    async fn until_state(&mut self, what: &str, pred: impl Fn(&RobotState) -> bool) -> RobotState {
        let deadline = Instant::now() + T;
        while Instant::now() < deadline {
            if let Some(s) = self.drain().into_iter().find(|s| pred(s)) {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        panic!(
            "{what}: not within {T:?}; last {:?}\n{}",
            self.last,
            self.log()
        );
    }
}

/// The farthest the hand got from `START` over `states` (m).
fn moved_from_start(states: &[RobotState]) -> f64 {
    states
        .iter()
        .map(|s| distance(&s.effectors[0].position, &START))
        .fold(0.0, f64::max)
}

/// The reproducer's arguments for `reach` with its start fixed at `START` and its goal
/// streamed, autostarting; then `extra`.
fn reach_args(extra: &[&str]) -> Vec<String> {
    let mut args = reach_args_no_autostart();
    args.push("--autostart".into());
    args.extend(strings(extra));
    args
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn autostart_without_frames_waits_holding_and_moves_once_poses_come() {
    let _one_at_a_time = serial().await;
    let mut rig = Rig::start("nofr", &reach_args(&[])).await;
    rig.publish_model(&reach_model("reach", 1)).await;
    let st = rig
        .until_status("the model is taken", |s| s.model_version == 1)
        .await;
    assert_eq!(st.state, ReproducerState::WaitingForFrames, "{st:?}");
    assert!(st.running, "autostarted: {st:?}");
    // One second without a goal pose: the hand does not move, the joint side holds (the
    // reproducer's COMMAND_HOLD), the skill's clock stays at 0, telemetry flows.
    let telemetry = rig
        .session
        .declare_subscriber(rig.keys.telemetry(&rig.robot))
        .with(zenoh::handlers::RingChannel::new(16))
        .await
        .unwrap();
    rig.drain();
    let states = rig.collect(Duration::from_secs(1)).await;
    assert!(states.len() > 500, "{} states in 1 s", states.len());
    let moved = moved_from_start(&states);
    println!(
        "waiting for frames: {} states in 1 s, the hand moved {moved:.2e} m, all holding: {}",
        states.len(),
        states.iter().all(holding)
    );
    assert!(moved < 1e-9, "the hand moved {moved} m without a goal pose");
    assert!(states.iter().all(holding), "a state without STATE_HOLDING");
    let st = rig.control(ControlCommand::Status, "").await;
    assert_eq!((st.state, st.t), (ReproducerState::WaitingForFrames, 0.0));
    let t: ReproducerTelemetry = next_decoded(&telemetry, T, "telemetry flows").await;
    assert_eq!(t.state, ReproducerState::WaitingForFrames);

    // Poses come: it runs and the hand moves toward the goal.
    rig.stream_goal("reach");
    rig.until_status("runs", |s| s.state == ReproducerState::Running)
        .await;
    rig.until_state("the hand moves", |s| {
        !holding(s) && distance(&s.effectors[0].position, &START) > 0.01
    })
    .await;
    // The 2 s motion ends: Done, driving toward the final attractor.
    let done = rig
        .until_status("done", |s| s.state == ReproducerState::Done)
        .await;
    assert!(done.t >= 1.99, "{done:?}");
    let end = rig.until_state("still driven", |s| !holding(s)).await;
    println!(
        "done at t = {:.3} s, the hand {:.1} mm from the goal",
        done.t,
        1e3 * distance(&end.effectors[0].position, &GOAL)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_stream_holds_within_its_age_and_resumes_where_it_was() {
    let _one_at_a_time = serial().await;
    const MAX_AGE_MS: u64 = 100;
    let max_age = MAX_AGE_MS.to_string();
    let mut rig = Rig::start("stale", &reach_args(&["--max-frame-age-ms", &max_age])).await;
    rig.stream_goal("reach");
    rig.publish_model(&reach_model("reach", 1)).await;
    rig.until_status("runs", |s| s.state == ReproducerState::Running)
        .await;
    rig.until_state("driven", |s| !holding(s)).await;
    tokio::time::sleep(Duration::from_millis(500)).await;

    // The stream stops: the joint side holds within max-age + 3 periods of the last pose's
    // capture, counted in the joint side's periods (its states), so that a late wake-up of
    // either process on a busy host does not count as the reproducer's delay.
    let after_ns = Arc::new(AtomicU64::new(0));
    let watcher = spin_until_hold(&rig.iox_prefix, &rig.robot, Arc::clone(&after_ns));
    tokio::time::sleep(Duration::from_millis(50)).await;
    rig.streaming.store(false, Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(20)).await;
    let last_pose = rig.last_pose_ns.load(Ordering::Relaxed);
    after_ns.store(last_pose, Ordering::Relaxed);
    let states = watcher.join().unwrap();
    let stale_from = last_pose + MAX_AGE_MS * 1_000_000;
    let held = *states
        .iter()
        .find(|s| holding(s) && s.timestamp_ns > last_pose)
        .unwrap_or_else(|| panic!("no hold\n{}", rig.log()));
    let last_fresh = states
        .iter()
        .rev()
        .find(|s| s.timestamp_ns <= stale_from)
        .expect("a state before the frame went stale");
    // Sequence numbers count the joint side's periods, states this side missed included.
    let periods = held.seq - last_fresh.seq - 1;
    let after_ms = held.timestamp_ns.saturating_sub(last_pose) as f64 / 1e6;
    println!(
        "stale: held {after_ms:.2} ms after the last pose's capture (max age {MAX_AGE_MS} ms), \
         {periods} joint-side periods after it went stale"
    );
    assert!(
        periods <= 3,
        "held {periods} periods ({after_ms} ms) after the pose went stale"
    );
    assert!(
        after_ms >= MAX_AGE_MS as f64 - 1.0,
        "held early: {after_ms} ms"
    );
    let st = rig
        .until_status("holding stale", |s| {
            s.state == ReproducerState::HoldingStale
        })
        .await;
    assert_ne!(st.stale_frames, 0, "{st:?}");
    let states = rig.collect(Duration::from_millis(300)).await;
    let still = rig.control(ControlCommand::Status, "").await;
    // The status names the stale frame, aged since the last pose arrived.
    let since_last_ms = (monotonic_ns() - last_pose) as f64 / 1e6;
    println!(
        "stale frames in the status: {:?} ({since_last_ms:.0} ms since the last pose)",
        still.stale
    );
    match still.stale.as_slice() {
        [StaleFrame {
            name,
            age_s: Some(age),
        }] => {
            assert_eq!(name, "goal");
            // Counted from the pose's capture time (this host's clock, as the test's), before
            // `since_last_ms` was taken.
            assert!(
                *age * 1e3 > MAX_AGE_MS as f64 && *age * 1e3 <= since_last_ms + 1.0,
                "{age}"
            );
        }
        other => panic!("the stale frame by name and age, got {other:?}"),
    }
    assert_eq!(still.t, st.t, "the clock stopped while holding");
    assert!(
        states.len() > 100 && states.iter().all(holding),
        "every state held"
    );
    let speed = states
        .last()
        .map(|s| distance(&s.effectors[0].velocity, &[0.0; 3]))
        .unwrap();
    assert!(speed < 0.01, "decelerated to rest: {speed} m/s");

    // Fresh poses: it resumes from the skill time where it held.
    rig.streaming.store(true, Ordering::Relaxed);
    let resumed = rig
        .until_status("resumes", |s| {
            s.state == ReproducerState::Running && s.t > still.t
        })
        .await;
    assert!(
        resumed.t - still.t < 0.2,
        "resumed at {} from {}",
        resumed.t,
        still.t
    );
    rig.until_state("driven again", |s| !holding(s)).await;
    println!(
        "stale: clock held at t = {:.3} s, resumed at {:.3} s",
        still.t, resumed.t
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operators_stop_sticks_across_a_new_model_until_start() {
    let _one_at_a_time = serial().await;
    let mut rig = Rig::start("stop", &reach_args(&[])).await;
    rig.stream_goal("reach");
    rig.publish_model(&reach_model("reach", 1)).await;
    rig.until_status("runs", |s| s.state == ReproducerState::Running)
        .await;
    let stopped = rig.control(ControlCommand::Stop, "").await;
    assert_eq!(stopped.state, ReproducerState::Stopped, "{stopped:?}");
    rig.publish_model(&reach_model("reach", 2)).await;
    let st = rig
        .until_status("the new model is taken", |s| s.model_version == 2)
        .await;
    assert_eq!(
        st.state,
        ReproducerState::Stopped,
        "a new model does not start: {st:?}"
    );
    rig.drain();
    let states = rig.collect(Duration::from_millis(300)).await;
    assert!(
        states.len() > 100 && states.iter().all(holding),
        "held while stopped"
    );
    let started = rig.control(ControlCommand::Start, "").await;
    assert!(started.running);
    rig.until_status("runs again", |s| s.state == ReproducerState::Running)
        .await;
    rig.until_state("driven", |s| !holding(s)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn select_skill_switches_from_a_hold_to_the_new_skills_model_and_frames() {
    let _one_at_a_time = serial().await;
    // `reach` binds its goal as streamed; `reach2` (from the bindings file) binds it fixed.
    let dir = temp_dir("select-bindings");
    let file = dir.join("bindings.toml");
    let start = format!("fixed:{},{},{}", START[0], START[1], START[2]);
    let goal = format!("fixed:{},{},{}", GOAL[0], GOAL[1] + 0.1, GOAL[2]);
    std::fs::write(
        &file,
        format!(
            "[skills.reach]\nframes = {{ start = \"{start}\", goal = \"stream\" }}\n\
             [skills.reach2]\nframes = {{ start = \"{start}\", goal = \"{goal}\" }}\n"
        ),
    )
    .unwrap();
    let file = file.to_str().unwrap().to_string();
    let mut rig = Rig::start(
        "select",
        &strings(&["--bindings", &file, "--skill", "reach", "--autostart"]),
    )
    .await;
    rig.stream_goal("reach");
    rig.publish_model(&reach_model("reach", 1)).await;
    rig.until_status("runs", |s| s.state == ReproducerState::Running)
        .await;

    // The switch: held at once, the old model dropped, nothing runs until reach2's model.
    let st = rig.control(ControlCommand::SelectSkill, "reach2").await;
    assert_eq!(
        (st.skill.as_str(), st.state),
        ("reach2", ReproducerState::Idle),
        "{st:?}"
    );
    assert_eq!(st.model_version, 0);
    rig.drain();
    let states = rig.collect(Duration::from_millis(200)).await;
    assert!(
        states.len() > 50 && states.iter().all(holding),
        "held after the switch"
    );
    // A model of the old skill is not taken any more.
    rig.publish_model(&reach_model("reach", 2)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        rig.control(ControlCommand::Status, "").await.model_version,
        0
    );
    // reach2's model: its goal is fixed, so it runs (autostart) from the motion's start.
    rig.publish_model(&reach_model("reach2", 1)).await;
    let running = rig
        .until_status("reach2 runs", |s| s.state == ReproducerState::Running)
        .await;
    assert_eq!(running.skill, "reach2");
    assert!(running.t < 0.5, "from the start: {running:?}");
    rig.until_state("driven", |s| !holding(s)).await;
}

/// The reproducer's arguments for `reach` (start fixed, goal streamed) without `--autostart`:
/// only an operator's Start runs it.
fn reach_args_no_autostart() -> Vec<String> {
    let start = format!("start=fixed:{},{},{}", START[0], START[1], START[2]);
    strings(&[
        "--skill",
        "reach",
        "--frame",
        &start,
        "--frame",
        "goal=stream",
    ])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_start_without_a_model_is_refused_and_not_kept_for_a_later_model() {
    let _one_at_a_time = serial().await;
    let mut rig = Rig::start("idle", &reach_args_no_autostart()).await;
    let refused = rig
        .ask_control(
            &control_request(ControlCommand::Start, 1.0, ""),
            Duration::from_secs(2),
        )
        .await;
    match &refused {
        Err(LinkError::Service { reply, .. }) => {
            assert_eq!(reply.code, ErrorCode::Conflict, "{reply:?}");
            assert!(reply.message.contains("no model yet"), "{}", reply.message);
            println!("Start while Idle: refused ({})", reply.message);
        }
        other => panic!("a Start while Idle must be refused, got {other:?}"),
    }
    let st = rig.control(ControlCommand::Status, "").await;
    assert_eq!(
        (st.state, st.running),
        (ReproducerState::Idle, false),
        "{st:?}"
    );

    // A model and fresh frames arrive later: Ready, and the hand does not move.
    rig.stream_goal("reach");
    rig.publish_model(&reach_model("reach", 1)).await;
    let st = rig
        .until_status("the model is taken", |s| s.model_version == 1)
        .await;
    assert_eq!(
        (st.state, st.running),
        (ReproducerState::Ready, false),
        "{st:?}"
    );
    rig.drain();
    let states = rig.collect(Duration::from_millis(500)).await;
    let moved = moved_from_start(&states);
    println!(
        "a model after the refused Start: {} states in 0.5 s, all holding: {}, the hand moved {moved:.2e} m",
        states.len(),
        states.iter().all(holding)
    );
    assert!(states.len() > 200, "{} states in 0.5 s", states.len());
    assert!(
        states.iter().all(holding) && moved < 1e-9,
        "moved without a Start"
    );

    // Only a new Start runs it.
    rig.control(ControlCommand::Start, "").await;
    rig.until_status("runs", |s| s.state == ReproducerState::Running)
        .await;
    rig.until_state("driven", |s| !holding(s)).await;
}

/// The lifecycle lines of a reproducer's log, as (from, to).
fn logged_transitions(log: &str) -> Vec<(String, String)> {
    let field = |line: &str, name: &str| {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(name))
            .map(str::to_string)
    };
    log.lines()
        .filter(|l| l.contains("lifecycle:"))
        .filter_map(|l| Some((field(l, "from=")?, field(l, "to=")?)))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_start_after_the_end_replays_and_each_transition_is_logged_once() {
    let _one_at_a_time = serial().await;
    let rig = Rig::start("done", &reach_args(&[])).await;
    rig.stream_goal("reach");
    rig.publish_model(&reach_model("reach", 1)).await;
    let done = rig
        .until_status("done", |s| s.state == ReproducerState::Done)
        .await;
    let start = ReproducerControl {
        requester: "test-operator".into(),
        ..control_request(ControlCommand::Start, 1.0, "")
    };
    let replay = rig
        .ask_control(&start, Duration::from_secs(2))
        .await
        .expect("a Start after Done");
    println!(
        "Done at t = {:.3} s; Start then: {} at t = {:.3} s",
        done.t, replay.state, replay.t
    );
    assert!(replay.t < 0.1, "a replay from the beginning: {replay:?}");
    assert!(
        matches!(
            replay.state,
            ReproducerState::Running | ReproducerState::WaitingForFrames
        ),
        "{replay:?}"
    );
    rig.until_status("done again", |s| s.state == ReproducerState::Done)
        .await;

    // The log is written off the loop, every 10 ms: give the last change a moment to reach it
    // (bounded; the assertions below say what is missing).
    let deadline = Instant::now() + Duration::from_secs(2);
    let dones = |log: &str| {
        let chain = logged_transitions(log);
        chain.iter().filter(|c| c.1 == "Done").count()
    };
    while dones(&rig.log()) < 2 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let log = rig.log();
    let chain = logged_transitions(&log);
    println!("logged transitions: {chain:?}");
    assert_eq!(chain.first().map(|c| c.0.as_str()), Some("Idle"), "{log}");
    // A chain: each change starts where the one before ended, so none is logged twice or lost.
    for pair in chain.windows(2) {
        assert_eq!(pair[0].1, pair[1].0, "{chain:?}");
    }
    let count = |from: &str, to: &str| chain.iter().filter(|c| c.0 == from && c.1 == to).count();
    assert_eq!(count("Running", "Done"), 2, "two motions: {chain:?}");
    assert_eq!(count("Done", "Running"), 1, "one replay: {chain:?}");
    assert!(
        log.lines().any(|l| l.contains("control request")
            && l.contains("test-operator")
            && l.contains("Start")),
        "the Start is logged with its requester:\n{log}"
    );
}

/// The trainer's side of the model key, played by the test: `latest` is what a model query is
/// answered with (nothing while `None`).
async fn answer_models(
    rig: &Rig,
    latest: Arc<std::sync::Mutex<Option<ModelMessage>>>,
) -> zenoh::query::Queryable<()> {
    rig.session
        .declare_queryable(rig.keys.model("reach"))
        .callback(move |query| {
            let answer = latest.lock().unwrap().clone();
            if let Some(m) = answer {
                tokio::spawn(async move {
                    let _ = query
                        .reply(query.key_expr().clone(), payload(&m))
                        .encoding(encoding::<ModelMessage>())
                        .await;
                });
            }
        })
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_maximal_version_does_not_lock_the_robot_out_and_an_older_trainer_is_followed() {
    let _one_at_a_time = serial().await;
    let rig = Rig::start("versions", &reach_args(&[])).await;
    let latest = Arc::new(std::sync::Mutex::new(None));
    let _trainer = answer_models(&rig, Arc::clone(&latest)).await;
    let set_latest = |v: u64| *latest.lock().unwrap() = Some(reach_model("reach", v));
    let version = |v: u64| move |s: &ReproducerStatus| s.model_version == v;

    set_latest(1);
    rig.publish_model(&reach_model("reach", 1)).await;
    rig.until_status("version 1 runs", version(1)).await;

    // One forged publication with the largest version: taken (it is newer), but the trainer's
    // next real version is followed from its answers, without an operator.
    rig.publish_model(&reach_model("reach", u64::MAX)).await;
    rig.until_status("the forged version is taken", version(u64::MAX))
        .await;
    set_latest(2);
    rig.publish_model(&reach_model("reach", 2)).await;
    let begun = Instant::now();
    rig.until_status("the trainer's version 2 runs again", version(2))
        .await;
    println!(
        "attack: a forged version u64::MAX; the trainer's next version 2 runs after {:.2} s (its answers to the model poll)",
        begun.elapsed().as_secs_f64()
    );

    // Forged again; an operator's Reset re-asks the trainer and takes its answer at once.
    rig.publish_model(&reach_model("reach", u64::MAX)).await;
    rig.until_status("forged again", version(u64::MAX)).await;
    let begun = Instant::now();
    rig.control(ControlCommand::Reset, "").await;
    rig.until_status("re-pinned by the Reset", version(2)).await;
    println!(
        "an operator's Reset re-pins to the trainer's version 2 in {:.2} s",
        begun.elapsed().as_secs_f64()
    );

    // A trainer restored from an older copy of its store (latest: version 1) appears: its
    // token makes the reproducer ask it, and its older answer is followed.
    set_latest(1);
    let begun = Instant::now();
    let _token = rig
        .session
        .liveliness()
        .declare_token(rig.keys.alive("trainer", "restored"))
        .await
        .unwrap();
    rig.until_status("the restored trainer's version 1 runs", version(1))
        .await;
    println!(
        "a restored trainer (latest version 1, the robot on 2) is followed after {:.2} s",
        begun.elapsed().as_secs_f64()
    );
    // Its next training is followed as usual.
    set_latest(2);
    rig.publish_model(&reach_model("reach", 2)).await;
    rig.until_status("its version 2 runs", version(2)).await;
    let log = rig.log();
    assert!(log.contains("re-pinned"), "the re-pins are logged:\n{log}");
}
