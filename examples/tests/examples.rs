//! The examples against a real reproducer: `publish-frame` streams the goal, `control-robot`
//! asks the status, `joint-controller` is the robot (iceoryx2 under a private prefix) and
//! `watch-telemetry` watches it; the model comes from this test's zenoh session (no trainer).
//! Needs `skillspring-reproducer` built (`cargo build --release --workspace`, deploy/test.sh).

use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, payload, Endpoints};
use skillspring_proto::wire::ModelMessage;
use skillspring_test_support::models::{jump_model, model_message};
use skillspring_test_support::{binary, free_port, sigterm, wait_output};

const EXAMPLES: [&str; 4] = [
    env!("CARGO_BIN_EXE_publish-frame"),
    env!("CARGO_BIN_EXE_watch-telemetry"),
    env!("CARGO_BIN_EXE_control-robot"),
    env!("CARGO_BIN_EXE_joint-controller"),
];

fn run(exe: &str, args: &[&str]) -> Output {
    Command::new(exe)
        .args(args)
        .output()
        .expect("run an example")
}

fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}stderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// A child that is stopped (SIGTERM, then SIGKILL after 5 s) when dropped, a failed test too.
struct Stopped(Option<Child>);

impl Stopped {
    fn stop(&mut self) -> Option<Output> {
        let child = self.0.take()?;
        sigterm(&child);
        Some(wait_output(child, Duration::from_secs(5)))
    }
}

impl Drop for Stopped {
    fn drop(&mut self) {
        self.stop();
    }
}

#[test]
fn every_example_answers_help() {
    for exe in EXAMPLES {
        let out = run(exe, &["--help"]);
        assert!(out.status.success(), "{exe}: {}", text(&out));
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Usage"),
            "{exe}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_examples_drive_a_real_reproducer() {
    let started = Instant::now();
    let pid = std::process::id();
    let (prefix, iox_prefix) = (format!("examples{pid}"), format!("sklex{pid}_"));
    let (robot, skill) = ("exarm", "exreach");
    let keys = Keys::new(&prefix).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // The examples connect to the reproducer itself (peers do not route for each other).
    let robot_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let log_dir = std::env::temp_dir().join(format!("skillspring-examples-{pid}"));
    std::fs::create_dir_all(&log_dir).unwrap();

    // The test's session serves the model (the reproducer asks for the latest at start).
    let session = Endpoints {
        listen: vec![endpoint.clone()],
        ..Default::default()
    }
    .open()
    .await
    .unwrap();
    // The attractor is the goal's origin throughout; one second of motion, then Done (still
    // driving).
    let model = model_message(skill, 1, &jump_model("goal", 0.0));
    let queryable = session.declare_queryable(keys.model(skill)).await.unwrap();
    let server = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let _ = query
                .reply(query.key_expr().clone(), payload(&model))
                .encoding(encoding::<ModelMessage>())
                .await;
        }
    });

    let log = std::fs::File::create(log_dir.join("reproducer.log")).unwrap();
    let mut reproducer = Stopped(Some(
        Command::new(binary("skillspring-reproducer"))
            .args(["--robot", robot, "--skill", skill, "--prefix", &prefix])
            .args(["--iox-prefix", &iox_prefix, "--connect", &endpoint])
            .args(["--listen", &robot_endpoint])
            .args(["--frame", "goal=stream", "--autostart"])
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start the reproducer"),
    ));
    // control-robot: the status, until autostart is in force and the model has reached the
    // reproducer (its loop takes it at its first tick, once there are states).
    let zenoh_args = [
        "--connect",
        robot_endpoint.as_str(),
        "--prefix",
        &prefix,
        "--robot",
        robot,
    ];
    let status = |command: &[&str]| {
        let args: Vec<&str> = zenoh_args.iter().chain(command).copied().collect();
        run(EXAMPLES[2], &args)
    };
    let ready = loop {
        let out = status(&["status"]);
        let line = String::from_utf8_lossy(&out.stdout).to_string();
        let log = std::fs::read_to_string(log_dir.join("reproducer.log")).unwrap_or_default();
        if out.status.success() && line.contains("running=true") && log.contains("model handed") {
            break line;
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no model in the reproducer: {}\nreproducer log:\n{log}",
            text(&out)
        );
        assert!(
            reproducer.0.as_mut().unwrap().try_wait().unwrap().is_none(),
            "the reproducer exited: {log}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    println!("control-robot status: {ready}");
    // Each a new process and session: its first query is answered (the reproducer's token and
    // queryable may reach it after it asked; it asks again within its timeout).
    let firsts: Vec<Output> = (0..25).map(|_| status(&["status"])).collect();
    let answered = firsts.iter().filter(|o| o.status.success()).count();
    println!("control-robot status, 25 processes one after another: {answered} answered at once");
    for out in &firsts {
        assert!(out.status.success(), "{}", text(out));
    }

    // publish-frame, once the reproducer listens (it answered): its poses reach it at once
    // instead of after a reconnection attempt.
    let mut publisher = Stopped(Some(
        Command::new(EXAMPLES[0])
            .args([
                "--connect",
                &robot_endpoint,
                "--prefix",
                &prefix,
                "--skill",
                skill,
            ])
            .args(["--frame", "goal", "--xyz", "0.2,0,0", "--seconds", "15"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start publish-frame"),
    ));

    std::thread::sleep(Duration::from_millis(500));

    // joint-controller for 1 s, watched by watch-telemetry.
    let watcher = Command::new(EXAMPLES[1])
        .args(zenoh_args)
        .args(["--count", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start watch-telemetry");
    let controller = run(
        EXAMPLES[3],
        &[
            "--robot",
            robot,
            "--iox-prefix",
            &iox_prefix,
            "--seconds",
            "1",
        ],
    );
    println!("joint-controller:\n{}", text(&controller));
    let watched = wait_output(watcher, Duration::from_secs(5));
    println!("watch-telemetry:\n{}", text(&watched));

    // An out-of-range time scale is an error reply: printed as an error, exit code 1.
    let refused = status(&["time-scale", "1000"]);
    println!("control-robot time-scale 1000:\n{}", text(&refused));

    let stopped = reproducer.stop().unwrap();
    let published = publisher.stop().unwrap();
    println!("publish-frame (stopped):\n{}", text(&published));
    server.abort();
    session.close().await.unwrap();

    let out = String::from_utf8_lossy(&controller.stdout).to_string();
    assert!(controller.status.success(), "{}", text(&controller));
    let done = out
        .lines()
        .find(|l| l.starts_with("done:"))
        .expect("a done line");
    let active: u64 = done
        .split_whitespace()
        .find_map(|w| w.strip_prefix("active="))
        .and_then(|n| n.parse().ok())
        .expect("active=N");
    // The reproducer answers from the first states on: most of the second is driven.
    assert!(active >= 500, "only {active} of 1000 periods driven: {out}");
    // ... and the point mass went to the goal frame's origin, (0.2, 0, 0).
    let x: f64 = out
        .lines()
        .find(|l| l.starts_with("t=1s"))
        .and_then(|l| l.split("x=[").nth(1)?.split(',').next()?.parse().ok())
        .expect("x at 1 s");
    assert!(
        (x - 0.2).abs() < 0.03,
        "x = {x} at 1 s, not near the goal's 0.2: {out}"
    );
    let watched_out = String::from_utf8_lossy(&watched.stdout).to_string();
    assert_eq!(watched_out.lines().count(), 20, "{}", text(&watched));
    assert!(
        watched_out.contains("Running") || watched_out.contains("Done"),
        "{watched_out}"
    );
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused));
    assert!(String::from_utf8_lossy(&refused.stderr).starts_with("error:"));
    assert!(
        stopped.status.success(),
        "the reproducer: {:?}",
        stopped.status
    );
    println!("took {:?}", started.elapsed());
    let _ = std::fs::remove_dir_all(&log_dir);
}
