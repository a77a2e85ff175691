//! Trainer, reproducer and joint-sim as three processes on loopback (an iceoryx2 prefix of this
//! test's own): train, run the skill while the goal frame moves, push the hand, kill and restart
//! each robot-side process.

use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachSituation, ReachTask};
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, encoding, payload};
use skillspring_proto::shm::*;
use skillspring_proto::wire::*;
use skillspring_proto::TrainingSettings;
use skillspring_test_support::session::{client, control_request, next_decoded};
use skillspring_test_support::shm::{iox_config, node, state_subscriber};
use skillspring_test_support::trainer::*;
use skillspring_test_support::*;

const T: Duration = Duration::from_secs(10);

/// `name` at log level info, its stderr appended to `log` (a restart's too).
fn spawn(name: &str, args: &[String], log: &Path) -> Process {
    Process::spawn_logging(name, args, log, "info")
}

fn pose(frame: &skillspring_model::frame::Frame) -> FramePose {
    FramePose {
        a: frame.a.transpose().as_slice().to_vec(),
        b: frame.b.as_slice().to_vec(),
        captured_ns: unix_ns(),
    }
}

/// The newest state the joint side published (a subscriber of the test's own).
struct Watch {
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>,
    last: Option<RobotState>,
}
impl Watch {
    fn newest(&mut self) -> Option<RobotState> {
        while let Ok(Some(s)) = self.sub.receive() {
            self.last = Some(*s);
        }
        self.last
    }
    /// Waits until `pred` holds for a fresh state, or panics after `timeout`.
    fn until(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&RobotState) -> bool,
    ) -> RobotState {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = self.newest() {
                if pred(&st) {
                    return st;
                }
            }
            assert!(
                Instant::now() < deadline,
                "{what}: not within {timeout:?}; last state {:?}",
                self.last.map(|s| (s.seq, s.flags, s.effectors[0].position))
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robot_follows_a_moving_goal_survives_pushes_and_restarts() {
    let dir = temp_dir("robot");
    let trainer = Trainer::start(free_port(), &dir.join("data"), &[]);
    let session = client(&trainer.endpoint).await;
    let keys = Keys::new("skill").unwrap();
    wait_until_serving(&session, &keys, T).await;

    // Train on demos of reaching a goal frame along its x axis (3-D, 3 frames).
    let demos = reach_demos(&ReachTask {
        dim: 3,
        demos: 6,
        ..ReachTask::default()
    });
    add_demos(&session, &keys, "reach", &demos, T)
        .await
        .expect("the demos are added");
    let _: TrainAccepted = ask(
        &session,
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
    while ask_empty::<ModelMessage>(&session, &keys.model("reach"), "")
        .await
        .is_err()
    {
        assert!(Instant::now() < deadline, "no model");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // A situation, and the goal it moves to mid-motion.
    let mut rng = Rng::seed(77);
    let situation = random_situation(3, true, &mut rng);
    let moved = ReachSituation {
        goal: random_situation(3, true, &mut rng).goal,
        ..situation.clone()
    };
    let start = situation.start.b.as_slice().to_vec();
    let frames_task = {
        let (session, keys) = (session.clone(), keys.clone());
        let (first, second) = (situation.clone(), moved.clone());
        tokio::spawn(async move {
            let begun = Instant::now();
            // 50 Hz frame stream, bounded: at most 40 s.
            while begun.elapsed() < Duration::from_secs(40) {
                let sit = if begun.elapsed() < Duration::from_millis(1200) {
                    &first
                } else {
                    &second
                };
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
        })
    };

    let prefix = format!("skl{}r_", std::process::id());
    let robot = "arm1";
    let start_arg = format!("{},{},{}", start[0], start[1], start[2]);
    let joint_args = robot_args(
        robot,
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
        robot,
        &prefix,
        &[
            "--skill",
            "reach",
            "--connect",
            &trainer.endpoint,
            "--autostart",
        ],
    );
    let mut joint = spawn("skillspring-joint-sim", &joint_args, &dir.join("joint.log"));
    let mut repro = spawn(
        "skillspring-reproducer",
        &repro_args,
        &dir.join("reproducer.log"),
    );

    let node = node(&iox_config(&prefix));
    let mut watch = Watch {
        sub: state_subscriber(&node, robot),
        last: None,
    };

    // It moves (commands arrive: the joint side is not holding), then a push mid-motion.
    watch.until("commands arrive", T, |s| {
        s.flags & STATE_HOLDING == 0 && s.seq > 10
    });
    tokio::time::sleep(Duration::from_millis(700)).await;
    let push =
        serde_json::json!({"effector": 0, "force": [0.0, 8.0, 0.0], "duration": 0.1}).to_string();
    let replies = session
        .get(keys.joint_push(robot))
        .payload(push)
        .timeout(T)
        .await
        .unwrap();
    assert!(
        replies.recv_async().await.unwrap().result().is_ok(),
        "the push is accepted"
    );

    // It ends at the moved goal's attractor end.
    let end = moved.goal.b.as_slice().to_vec();
    let settled = watch.until("reaches the moved goal", Duration::from_secs(15), |s| {
        distance(&s.effectors[0].position, &end) < 0.01
            && distance(&s.effectors[0].velocity, &[0.0; 3]) < 0.01
    });
    println!(
        "settled {:.1} mm from the moved goal",
        1e3 * distance(&settled.effectors[0].position, &end)
    );

    // Kill the reproducer: the joint side holds within its watchdog.
    repro.kill();
    let killed = Instant::now();
    let held = watch.until("holds after the reproducer dies", T, |s| {
        s.flags & STATE_HOLDING != 0
    });
    println!(
        "holding {:?} after the kill (state {})",
        killed.elapsed(),
        held.seq
    );
    // Restart it: commands return.
    let mut repro = spawn(
        "skillspring-reproducer",
        &repro_args,
        &dir.join("reproducer.log"),
    );
    watch.until("resumes after the reproducer restarts", T, |s| {
        s.flags & STATE_HOLDING == 0
    });

    // Kill and restart the joint side: the reproducer re-attaches.
    joint.kill();
    let mut joint = spawn("skillspring-joint-sim", &joint_args, &dir.join("joint.log"));
    let before = watch.newest().map_or(0, |s| s.seq);
    let resumed = watch.until("the new joint side publishes", T, |s| s.seq < before);
    let resumed = watch.until("and keeps getting them", T, |s| {
        s.seq > resumed.seq + 200 && s.flags & STATE_HOLDING == 0
    });
    println!("re-attached: state {} not holding", resumed.seq);
    let c = |command, time_scale| control(&session, &keys, robot, command, time_scale);
    let status = c(ControlCommand::Status, 1.0).await.unwrap();
    assert_eq!((status.skill.as_str(), status.model_version), ("reach", 1));
    assert!(status.running && status.ticks > 0, "{status:?}");

    // Control: time scaling, pause (the skill's clock stops), reset (back to 0, paused).
    assert_eq!(
        c(ControlCommand::SetTimeScale, 0.5)
            .await
            .unwrap()
            .time_scale,
        0.5
    );
    assert!(
        c(ControlCommand::SetTimeScale, -1.0).await.is_err(),
        "a negative time scale is refused"
    );
    c(ControlCommand::Stop, 1.0).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let a = c(ControlCommand::Status, 1.0).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let b = c(ControlCommand::Status, 1.0).await.unwrap();
    assert!(
        !b.running && a.t == b.t && b.ticks > a.ticks,
        "paused: the clock holds while ticks go on ({a:?} then {b:?})"
    );
    c(ControlCommand::Reset, 1.0).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let r = c(ControlCommand::Status, 1.0).await.unwrap();
    assert_eq!((r.running, r.t), (false, 0.0));
    c(ControlCommand::Start, 1.0).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let g = c(ControlCommand::Status, 1.0).await.unwrap();
    assert!(
        g.running && g.t > 0.05 && g.t < 0.3,
        "restarted at half speed: t = {} after 0.3 s",
        g.t
    );

    // Telemetry: downsampled records with the model's sizes.
    let telemetry = session
        .declare_subscriber(keys.telemetry(robot))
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
    frames_task.abort();
    repro.kill();
    joint.kill();
}

/// One control query to the reproducer of `robot`.
async fn control(
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    command: ControlCommand,
    time_scale: f64,
) -> Result<ReproducerStatus, skillspring_proto::link::LinkError> {
    let request = control_request(command, time_scale, "");
    skillspring_test_support::session::control(session, keys, robot, &request, T).await
}
