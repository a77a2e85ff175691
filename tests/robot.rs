//! Trainer, reproducer and joint-sim as three processes on loopback (an iceoryx2 prefix of each
//! test's own), one test per feature: the skill trained by the trainer follows a goal frame
//! that moves mid-motion through a push; the joint side holds when the reproducer dies and
//! runs again when it returns; the reproducer re-attaches to a restarted joint side; a Stop
//! pauses the skill's clock and a Reset rewinds it; a time scale of 0.5 runs the clock at half
//! speed (measured against the wall clock); telemetry carries the model's sizes. Each waits on
//! what it observes (a state, a status reply, a telemetry sample) within a deadline, never on
//! a sleep; the tests run one at a time (`serial`).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachSituation, ReachTask};
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, encoding, payload};
use skillspring_proto::wire::*;
use skillspring_proto::TrainingSettings;
use skillspring_test_support::session::{client, control_request, next_decoded, serial};
use skillspring_test_support::shm::{holding, StateLog};
use skillspring_test_support::trainer::*;
use skillspring_test_support::*;

const T: Duration = Duration::from_secs(10);
const ROBOT: &str = "arm1";
/// The commanded time scale, and how far the measured one may be from it.
const HALF: f64 = 0.5;
const SCALE_TOLERANCE: f64 = 0.1;

/// The situation's seed: its first draw is the situation, its second the moved goal.
const SEED: u64 = 77;

fn moved_goal() -> skillspring_model::frame::Frame {
    let mut rng = Rng::seed(SEED);
    let _situation = random_situation(3, true, &mut rng);
    random_situation(3, true, &mut rng).goal
}

/// `name` at log level info, its stderr appended to `log` (a restart's too).
fn spawn(name: &str, args: &[String], log: &Path) -> Process {
    Process::spawn_logging(name, args, log, "info")
}

/// joint-sim with `args`, its log `dir/joint.log`.
fn spawn_joint_side(args: &[String], dir: &Path) -> Process {
    spawn("skillspring-joint-sim", args, &dir.join("joint.log"))
}

/// The reproducer with `args`, its log `dir/reproducer.log`.
fn spawn_reproducer(args: &[String], dir: &Path) -> Process {
    spawn("skillspring-reproducer", args, &dir.join("reproducer.log"))
}

fn pose(frame: &skillspring_model::frame::Frame) -> FramePose {
    FramePose {
        a: frame.a.transpose().as_slice().to_vec(),
        b: frame.b.as_slice().to_vec(),
        captured_ns: unix_ns(),
    }
}

/// A skill trained by the trainer on reach demos (3-D, 3 frames), its frames streamed at
/// 50 Hz from a situation the test may move, joint-sim and the reproducer (`--autostart`)
/// running it, every state caught; running (commands arrive) when `start` returns.
struct Rig {
    dir: PathBuf,
    session: zenoh::Session,
    keys: Keys,
    /// The situation the frame stream sends (a test moves its goal).
    situation: Arc<Mutex<ReachSituation>>,
    frames: tokio::task::JoinHandle<()>,
    joint_args: Vec<String>,
    repro_args: Vec<String>,
    joint: Process,
    repro: Process,
    states: StateLog,
    _trainer: Trainer,
    _serial: tokio::sync::MutexGuard<'static, ()>,
}

impl Rig {
    async fn start(name: &str) -> Rig {
        let serial = serial().await;
        let dir = temp_dir(name);
        let trainer = Trainer::start(free_port(), &dir.join("data"), &[]);
        let session = client(&trainer.endpoint).await;
        let keys = Keys::new("skill").unwrap();
        wait_until_serving(&session, &keys, T).await;
        train(&session, &keys).await;

        let situation = random_situation(3, true, &mut Rng::seed(SEED));
        let start = situation.start.b.as_slice().to_vec();
        let situation = Arc::new(Mutex::new(situation));
        let frames = tokio::spawn(stream_frames(
            session.clone(),
            keys.clone(),
            Arc::clone(&situation),
        ));

        let prefix = format!("skl{}r{name}_", std::process::id());
        let start_arg = format!("{},{},{}", start[0], start[1], start[2]);
        let joint_args = robot_args(
            ROBOT,
            &prefix,
            &[
                "--start",
                &start_arg,
                "--connect",
                &trainer.endpoint,
                "--listen",
                "tcp/127.0.0.1:0",
            ],
        );
        let repro_args = robot_args(
            ROBOT,
            &prefix,
            &[
                "--skill",
                "reach",
                "--connect",
                &trainer.endpoint,
                "--autostart",
            ],
        );
        let states = StateLog::start(&prefix, ROBOT);
        let rig = Rig {
            joint: spawn_joint_side(&joint_args, &dir),
            repro: spawn_reproducer(&repro_args, &dir),
            dir,
            session,
            keys,
            situation,
            frames,
            joint_args,
            repro_args,
            states,
            _trainer: trainer,
            _serial: serial,
        };
        // It moves: commands arrive, the joint side is not holding.
        rig.states
            .until("commands arrive", T, |s| !holding(s) && s.seq > 10)
            .await;
        rig
    }

    /// One control query to the reproducer, and the wall-clock midpoint of its round trip.
    async fn control_timed(
        &self,
        command: ControlCommand,
        time_scale: f64,
    ) -> (
        Result<ReproducerStatus, skillspring_proto::link::LinkError>,
        Instant,
    ) {
        let request = control_request(command, time_scale, "");
        let sent = Instant::now();
        let reply = skillspring_test_support::session::control(
            &self.session,
            &self.keys,
            ROBOT,
            &request,
            T,
        )
        .await;
        (reply, sent + sent.elapsed() / 2)
    }

    async fn control(&self, command: ControlCommand, time_scale: f64) -> ReproducerStatus {
        let (reply, _) = self.control_timed(command, time_scale).await;
        reply.unwrap_or_else(|e| panic!("{command:?}: {e}"))
    }

    /// Polls the status until `pred` holds (or panics after `timeout`); with the reply's
    /// wall-clock midpoint.
    async fn status_until(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&ReproducerStatus) -> bool,
    ) -> (ReproducerStatus, Instant) {
        let deadline = Instant::now() + timeout;
        loop {
            let (reply, at) = self.control_timed(ControlCommand::Status, 1.0).await;
            if let Ok(status) = &reply {
                if pred(status) {
                    return (status.clone(), at);
                }
            }
            assert!(
                Instant::now() < deadline,
                "{what}: not within {timeout:?}; last status {reply:?}\n--- reproducer\n{}",
                self.repro.log_tail()
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.frames.abort();
    }
}

/// Demos of reaching a goal frame along its x axis (3-D, 3 frames), trained with K = 5; waits
/// for the model.
async fn train(session: &zenoh::Session, keys: &Keys) {
    let demos = reach_demos(&ReachTask {
        dim: 3,
        demos: 6,
        ..ReachTask::default()
    });
    add_demos(session, keys, "reach", &demos, T)
        .await
        .expect("the demos are added");
    let _: TrainAccepted = ask(
        session,
        &keys.train("reach"),
        "",
        Some(&TrainRequest {
            settings: TrainingSettings::with_components(5),
        }),
        T,
    )
    .await
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while ask_empty::<ModelMessage>(session, &keys.model("reach"), "")
        .await
        .is_err()
    {
        assert!(Instant::now() < deadline, "no model");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The frames of `situation` at 50 Hz, bounded: at most 60 s.
async fn stream_frames(session: zenoh::Session, keys: Keys, situation: Arc<Mutex<ReachSituation>>) {
    let begun = Instant::now();
    while begun.elapsed() < Duration::from_secs(60) {
        let sit = situation.lock().unwrap().clone();
        for (name, f) in [
            ("start", &sit.start),
            ("goal", &sit.goal),
            ("distractor", sit.distractor.as_ref().unwrap()),
        ] {
            let _ = session
                .put(keys.frame("reach", name), payload(&pose(f)))
                .encoding(encoding::<FramePose>())
                .await;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_trained_skill_follows_a_goal_moved_mid_motion_through_a_push() {
    let rig = Rig::start("follow").await;
    // A quarter into the motion (2 s), the goal moves.
    rig.status_until("a quarter of the motion", T, |s| s.t >= 0.5)
        .await;
    let moved = moved_goal();
    let end = moved.b.as_slice().to_vec();
    rig.situation.lock().unwrap().goal = moved;

    // Further on, a push.
    let (pushed_at, _) = rig.status_until("mid-motion", T, |s| s.t >= 0.8).await;
    let push =
        serde_json::json!({"effector": 0, "force": [0.0, 8.0, 0.0], "duration": 0.1}).to_string();
    let replies = rig
        .session
        .get(rig.keys.joint_push(ROBOT))
        .payload(push)
        .timeout(T)
        .await
        .unwrap();
    assert!(
        replies.recv_async().await.unwrap().result().is_ok(),
        "the push is accepted"
    );

    // It ends at the moved goal's attractor end, at rest.
    let settled = rig
        .states
        .until("reaches the moved goal", Duration::from_secs(15), |s| {
            distance(&s.effectors[0].position, &end) < 0.01
                && distance(&s.effectors[0].velocity, &[0.0; 3]) < 0.01
        })
        .await;
    println!(
        "pushed at t = {:.2} s; settled {:.1} mm from the moved goal",
        pushed_at.t,
        1e3 * distance(&settled.effectors[0].position, &end)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_joint_side_holds_when_the_reproducer_dies_and_runs_when_it_returns() {
    let mut rig = Rig::start("reprorestart").await;
    rig.repro.kill();
    let (killed, from) = (Instant::now(), rig.states.len());
    let held = rig
        .states
        .until_after(from, "holds after the reproducer dies", T, holding)
        .await;
    println!(
        "holding {:?} after the kill (state {})",
        killed.elapsed(),
        held.seq
    );
    let from = rig.states.len();
    rig.repro = spawn_reproducer(&rig.repro_args, &rig.dir);
    let resumed = rig
        .states
        .until_after(from, "runs after the reproducer restarts", T, |s| {
            !holding(s)
        })
        .await;
    println!("commands again at state {}", resumed.seq);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_reproducer_reattaches_to_a_restarted_joint_side() {
    let mut rig = Rig::start("jointrestart").await;
    let before = rig.states.newest().map_or(0, |s| s.seq);
    rig.joint.kill();
    let from = rig.states.len();
    rig.joint = spawn_joint_side(&rig.joint_args, &rig.dir);
    // The new joint side counts its states from 0 again.
    let first = rig
        .states
        .until_after(from, "the new joint side publishes", T, |s| s.seq < before)
        .await;
    let resumed = rig
        .states
        .until_after(from, "and its states are answered", T, |s| {
            s.seq > first.seq + 200 && !holding(s)
        })
        .await;
    println!("re-attached: state {} not holding", resumed.seq);
    let status = rig.control(ControlCommand::Status, 1.0).await;
    assert_eq!((status.skill.as_str(), status.model_version), ("reach", 1));
    assert!(status.running && status.ticks > 0, "{status:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_pauses_the_skill_clock_and_a_reset_rewinds_it() {
    let rig = Rig::start("pause").await;
    // Into the motion, so that the paused clock is not at its start.
    rig.status_until("into the motion", T, |s| s.t >= 0.2).await;
    rig.control(ControlCommand::Stop, 1.0).await;
    let (a, _) = rig
        .status_until("stopped", T, |s| {
            !s.running && s.state == ReproducerState::Stopped
        })
        .await;
    // 200 more ticks (0.2 s at 1 kHz): the clock has not moved.
    let (b, _) = rig
        .status_until("ticks go on", T, |s| s.ticks > a.ticks + 200)
        .await;
    assert!(
        !b.running && a.t == b.t,
        "paused: the clock holds while ticks go on ({a:?} then {b:?})"
    );
    rig.control(ControlCommand::Reset, 1.0).await;
    let (r, _) = rig.status_until("reset", T, |s| s.t == 0.0).await;
    assert_eq!((r.running, r.t), (false, 0.0), "{r:?}");
    println!(
        "paused at t = {:.3} s over {} ticks; reset to 0",
        a.t,
        b.ticks - a.ticks
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_time_scale_of_one_half_runs_the_skill_clock_at_half_speed() {
    let rig = Rig::start("timescale").await;
    let set = rig.control(ControlCommand::SetTimeScale, HALF).await;
    assert_eq!(set.time_scale, HALF);
    let (refused, _) = rig.control_timed(ControlCommand::SetTimeScale, -1.0).await;
    assert!(
        refused.is_err(),
        "a negative time scale is refused: {refused:?}"
    );

    // From the motion's beginning (2 s of skill time), so that the clock runs throughout.
    rig.control(ControlCommand::Reset, 1.0).await;
    rig.status_until("reset", T, |s| s.t == 0.0).await;
    rig.control(ControlCommand::Start, 1.0).await;
    let (first, at_first) = rig
        .status_until("runs again", T, |s| {
            s.state == ReproducerState::Running && s.t > 0.0
        })
        .await;
    // 0.6 s of skill time, about 1.2 s of wall-clock time at half speed.
    let (last, at_last) = rig
        .status_until("the clock advances", T, |s| s.t >= first.t + 0.6)
        .await;
    let wall = (at_last - at_first).as_secs_f64();
    let scale = (last.t - first.t) / wall;
    println!(
        "time scale {scale:.4}: the skill's clock {:.3} s -> {:.3} s over {wall:.3} s",
        first.t, last.t
    );
    assert_eq!(last.time_scale, HALF);
    assert!(
        (scale - HALF).abs() <= SCALE_TOLERANCE * HALF,
        "measured time scale {scale}, commanded {HALF} ({first:?} then {last:?})"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_carries_the_models_sizes_and_relevances() {
    let rig = Rig::start("telemetry").await;
    let telemetry = rig
        .session
        .declare_subscriber(rig.keys.telemetry(ROBOT))
        .with(zenoh::handlers::RingChannel::new(16))
        .await
        .unwrap();
    let t: ReproducerTelemetry = next_decoded(&telemetry, T, "telemetry flows").await;
    assert_eq!(
        (
            t.attractor.len(),
            t.attractor_cov.len(),
            t.stiffness.len(),
            t.relevance.len(),
            t.input.len()
        ),
        (3, 9, 9, 3, 1)
    );
    assert!(
        (t.relevance.iter().sum::<f64>() - 1.0).abs() < 1e-9 && t.stale_frames == 0,
        "{t:?}"
    );
    // r_jd, P x D row-major ([j][d]): along each world axis the frames' relevance sums to 1.
    let (p, d) = (t.relevance.len(), t.x.len());
    assert_eq!((t.relevance_axes.len(), d), (p * d, 3), "{t:?}");
    for axis in 0..d {
        let column: Vec<f64> = (0..p).map(|j| t.relevance_axes[j * d + axis]).collect();
        assert!(
            column.iter().all(|r| (0.0..=1.0).contains(r))
                && (column.iter().sum::<f64>() - 1.0).abs() < 1e-9,
            "axis {axis}: {column:?} in {t:?}"
        );
    }
}
