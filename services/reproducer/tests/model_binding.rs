//! The reproducer as a process on loopback, fed models that do not match its binding after a
//! good one: a 2-D model (the first accepted one is 3-D) and one with a frame name that is not
//! bound (neither a `--frame` flag nor a frame of the first model). Both are refused and
//! counted (`refused_models` at exit) and the good model's version still runs (Status). The
//! test stands in for the joint side: it publishes robot states over iceoryx2, so that the loop
//! ticks and takes the models handed to it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use skillspring_model::synthetic::ReachTask;
use skillspring_proto::link::encoding;
use skillspring_proto::shm::{monotonic_ns, RobotState};
use skillspring_proto::wire::*;
use skillspring_test_support::models::{model_message, trained_reach};
use skillspring_test_support::shm::{node, state_service};
use zenoh::Session;

mod support;
use skillspring_test_support::logged_count;
use support::*;

/// A reach model message (frames start, goal, distractor) of dimension `dim`, with frame
/// `rename.0` renamed to `rename.1` if given.
fn reach_model(dim: usize, version: u64, rename: Option<(&str, &str)>) -> Vec<u8> {
    reach_model_with_kp(dim, version, rename, None)
}

/// [`reach_model`] with its stiffness kp set to `kp` if given.
fn reach_model_with_kp(
    dim: usize,
    version: u64,
    rename: Option<(&str, &str)>,
    kp: Option<f64>,
) -> Vec<u8> {
    let task = ReachTask {
        dim,
        demos: 4,
        samples: 100,
        ..ReachTask::default()
    };
    let mut model = trained_reach(&task, 3);
    if let Some((from, to)) = rename {
        let j = model
            .info
            .frame_names
            .iter()
            .position(|n| n == from)
            .unwrap();
        model.info.frame_names[j] = to.into();
    }
    if let Some(kp) = kp {
        model.info.kp = kp;
    }
    encode(&model_message("reach", version, &model))
}

/// Publishes a robot state every millisecond on the robot's state service until `stop`.
fn joint_side(robot: &str, iox_prefix: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    let config = skillspring_reproducer::rt::iox_config(Some(iox_prefix)).unwrap();
    let robot = robot.to_string();
    std::thread::spawn(move || {
        let node = node(&config);
        let publisher = state_service(&node, &robot)
            .publisher_builder()
            .create()
            .unwrap();
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            seq += 1;
            let state = RobotState {
                seq,
                timestamp_ns: monotonic_ns(),
                effector_count: 1,
                ..Default::default()
            };
            let _ = publisher.send_copy(state);
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

async fn status(session: &Session, key: &str) -> ReproducerStatus {
    control(session, key, status_query())
        .await
        .expect("a status reply")
        .expect("a status")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_that_do_not_match_the_binding_are_refused_and_the_good_one_runs_on() {
    let tag = format!("rb{}", std::process::id());
    let robot = "binding";
    let stop = Arc::new(AtomicBool::new(false));
    let joint = joint_side(robot, &prefixes(&tag).1, Arc::clone(&stop));
    let (mut live, _) = LiveReproducer::start(&tag, robot, &["--autostart"]).await;
    let (session, keys, key) = (&live.session, &live.keys, &live.key);
    let reproducer = &mut live.process;

    // The good model (3-D), running once the loop took it.
    let model_key = keys.model("reach");
    let put_model = |bytes| put(session, &model_key, bytes, encoding::<ModelMessage>());
    put_model(reach_model(3, 1, None)).await;
    let deadline = Instant::now() + WAIT;
    loop {
        let st = status(session, key).await;
        if st.model_version == 1 {
            assert!(st.running, "autostarted by the first model");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{st:?}\n{}",
            reproducer.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // Newer, but 2-D; then 3-D with `goal` renamed to a frame nobody bound.
    put_model(reach_model(2, 5, None)).await;
    // Refusals log one line a second at most: past it, so that both reasons are logged.
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let renamed = reach_model(3, 6, Some(("goal", "elsewhere")));
    put_model(renamed).await;
    tokio::time::sleep(Duration::from_millis(1100)).await;
    // Right in shape, but stiffer than --max-kp (its default, 1000).
    let stiff = reach_model_with_kp(3, 7, None, Some(5000.0));
    put_model(stiff).await;
    // Long enough for a loop ticking every millisecond to take a model handed to it.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = status(session, key).await;
    assert_eq!(
        after.model_version,
        1,
        "{after:?}\n{}",
        reproducer.log_text()
    );
    assert!(after.running);
    assert_eq!(after.refused_models, 3, "counted in the status: {after:?}");

    assert!(
        reproducer.terminates_cleanly(WAIT),
        "{}",
        reproducer.log_text()
    );
    stop.store(true, Ordering::Relaxed);
    joint.join().unwrap();
    let log = reproducer.log_text();
    assert_eq!(logged_count(&log, "refused_models"), Some(3), "{log}");
    assert!(
        log.contains("its stiffness kp = 5000 is above --max-kp 1000"),
        "{log}"
    );
    assert!(
        log.contains("it has D = 2; the running binding has D = 3"),
        "{log}"
    );
    assert!(log.contains("its frame `elsewhere` is not bound"), "{log}");
    let _ = std::fs::remove_file(&reproducer.log);
    session.close().await.unwrap();
}
