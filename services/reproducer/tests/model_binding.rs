//! The reproducer as a process on loopback, fed models that do not match its binding after a
//! good one: a 2-D model (the first accepted one is 3-D) and one with a frame name that is not
//! bound (neither a `--frame` flag nor a frame of the first model). Both are refused and
//! counted (`refused_models` at exit) and the good model's version still runs (Status). The
//! test stands in for the joint side: it publishes robot states over iceoryx2, so that the loop
//! ticks and takes the models handed to it.

use std::ops::ControlFlow;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_model::train::train;
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, Endpoints};
use skillspring_proto::shm::{monotonic_ns, RobotState, ShmServices};
use skillspring_proto::wire::*;
use skillspring_proto::TrainingSettings;
use zenoh::Session;

mod support;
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
    let demos = reach_demos(&ReachTask {
        dim,
        demos: 4,
        samples: 100,
        ..ReachTask::default()
    });
    let mut model = train(&demos, &TrainingSettings::with_components(3), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    if let Some((from, to)) = rename {
        let j = model.frame_names.iter().position(|n| n == from).unwrap();
        model.frame_names[j] = to.into();
    }
    if let Some(kp) = kp {
        model.kp = kp;
    }
    encode(&ModelMessage {
        skill: "reach".into(),
        version,
        model: WireModel::from_model_file(&model.to_file()).unwrap(),
    })
}

/// Publishes a robot state every millisecond on the robot's state service until `stop`.
fn joint_side(robot: &str, iox_prefix: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    let config = skillspring_reproducer::rt::iox_config(Some(iox_prefix)).unwrap();
    let name = ShmServices::for_robot(robot).state;
    std::thread::spawn(move || {
        let node = NodeBuilder::new()
            .config(&config)
            .create::<ipc::Service>()
            .unwrap();
        let service = node
            .service_builder(&ServiceName::new(&name).unwrap())
            .publish_subscribe::<RobotState>()
            .open_or_create()
            .unwrap();
        let publisher = service.publisher_builder().create().unwrap();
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
    let (robot, zenoh_prefix, iox_prefix) = ("binding", format!("{tag}z"), format!("{tag}_"));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = Endpoints {
        mode: Some("peer".into()),
        listen: vec![endpoint.clone()],
        ..Default::default()
    }
    .open()
    .await
    .expect("the test's zenoh session");
    let stop = Arc::new(AtomicBool::new(false));
    let joint = joint_side(robot, &iox_prefix, Arc::clone(&stop));
    let log = std::env::temp_dir().join(format!("{tag}-reproducer.log"));
    let child = Command::new(env!("CARGO_BIN_EXE_skillspring-reproducer"))
        .args([
            "--robot",
            robot,
            "--skill",
            "reach",
            "--frame",
            "goal=stream",
        ])
        .args(["--prefix", &zenoh_prefix, "--iox-prefix", &iox_prefix])
        .args(["--connect", &endpoint, "--autostart"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("a log file"))
        .spawn()
        .expect("start skillspring-reproducer");
    let mut reproducer = Reproducer { child, log };
    let keys = Keys::new(&zenoh_prefix).unwrap();
    let key = keys.reproducer_control(robot);
    let deadline = Instant::now() + WAIT;
    while control(&session, &key, status_query()).await.is_none() {
        assert!(
            Instant::now() < deadline,
            "no status\n{}",
            reproducer.log_text()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // The good model (3-D), running once the loop took it.
    let model_key = keys.model("reach");
    put(
        &session,
        &model_key,
        reach_model(3, 1, None),
        encoding::<ModelMessage>(),
    )
    .await;
    let deadline = Instant::now() + WAIT;
    loop {
        let st = status(&session, &key).await;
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
    put(
        &session,
        &model_key,
        reach_model(2, 5, None),
        encoding::<ModelMessage>(),
    )
    .await;
    // Refusals log one line a second at most: past it, so that both reasons are logged.
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let renamed = reach_model(3, 6, Some(("goal", "elsewhere")));
    put(&session, &model_key, renamed, encoding::<ModelMessage>()).await;
    tokio::time::sleep(Duration::from_millis(1100)).await;
    // Right in shape, but stiffer than --max-kp (its default, 1000).
    let stiff = reach_model_with_kp(3, 7, None, Some(5000.0));
    put(&session, &model_key, stiff, encoding::<ModelMessage>()).await;
    // Long enough for a loop ticking every millisecond to take a model handed to it.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = status(&session, &key).await;
    assert_eq!(
        after.model_version,
        1,
        "{after:?}\n{}",
        reproducer.log_text()
    );
    assert!(after.running);
    assert_eq!(after.refused_models, 3, "counted in the status: {after:?}");

    assert!(reproducer.terminate(), "{}", reproducer.log_text());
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
