//! Teach mode and the effector poses, with joint-sim as a separate process: a scripted
//! demonstration moves a compliant hand by exactly the displacement its impulse gives while a
//! reproducer's commands are ignored; the poses arrive over zenoh (loopback, multicast scouting
//! off) on `<prefix>/joint/<robot>/effector/<n>` at about `--pose-rate`, stamped with their
//! measurement time; `--pose-rate 0` publishes none; bad values are refused at start. Timing is
//! asserted only in wide bands (counts between 30 % and 150 % of the rate).

mod support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use skillspring_proto::link::decode_payload;
use skillspring_proto::shm::RobotState;
use skillspring_proto::wire::{encoding_of, unix_ns, FramePose};
use skillspring_test_support::session::listening_session;
use skillspring_test_support::shm::holding;
use skillspring_test_support::{free_port, wait_output};
use support::*;
use zenoh::sample::Sample;

const WAIT: Duration = Duration::from_secs(10);

/// Where a compliant hand comes to rest after pushes of total impulse `impulse` (N s) on
/// mass `mass` (kg) under teach damping `c` (1/s): `F T / (m c)`. Exact for the plant's
/// semi-implicit Euler too: a velocity step `dv` becomes `v_k = dv (1 - c dt)^k` and moves the
/// hand `sum_k v_k dt = dv / c`, whatever the timing of the pushes (the system is linear).
fn rest_displacement(impulse: f64, mass: f64, c: f64) -> f64 {
    impulse / (mass * c)
}

/// The impulse of a push of `force` (N) lasting `duration` (s) as the loop applies it: whole
/// periods of `DT`.
fn impulse(force: f64, duration: f64) -> f64 {
    force * (duration / DT).round() * DT
}

#[test]
fn in_teach_mode_commands_are_ignored_and_a_scripted_demonstration_moves_the_hand_by_its_impulse() {
    let (prefix, robot, dir) = per_test("teach");
    // A demonstration along +y: a staircase of constant pushes (the script's only shape), a
    // gentle start, a firmer middle, a gentle end.
    let pushes = [(0.3, 1.5, 0.2), (0.5, 3.0, 0.2), (0.7, 1.5, 0.2)];
    let script = dir.join("demonstration.json");
    let entries: Vec<String> = pushes
        .iter()
        .map(|(t, f, d)| {
            format!(r#"{{"t": {t}, "effector": 0, "force": [0, {f}, 0], "duration": {d}}}"#)
        })
        .collect();
    std::fs::write(&script, format!("[{}]", entries.join(","))).unwrap();
    let (mass, c) = (1.0, 10.0);
    let total: f64 = pushes.iter().map(|(_, f, d)| impulse(*f, *d)).sum();
    let start = [0.1, 0.2, 0.3];
    // 1.2 N s on 1 kg at c = 10/s: 12 cm.
    let expected_y = start[1] + rest_displacement(total, mass, c);
    assert!((expected_y - start[1] - 0.12).abs() < 1e-12);

    // A reproducer answering every state with an acceleration that would move the hand along
    // x and z (and back along y); a watchdog of 100 so that its commands stay fresh.
    let peer = Peer::reproducer(&prefix, &robot, true, WAIT);
    let mut sim = joint_sim(
        &prefix,
        &robot,
        dir.join("sim.log"),
        &[
            "--teach",
            "--teach-damping",
            &c.to_string(),
            "--mass",
            &mass.to_string(),
            "--start",
            "0.1,0.2,0.3",
            "--watchdog",
            "100",
            "--script",
            script.to_str().unwrap(),
        ],
    );
    peer.wait_for(WAIT, |_| true).expect("a first state");
    let seen = peer.reproduce_for(Duration::from_millis(2000), [5.0, -5.0, 5.0]);
    assert!(seen.len() > 500, "{} states in 2 s", seen.len());
    // Let go: at rest once the velocity is below 1e-7 m/s (the rest of the way is v / c,
    // 1e-8 m); e^(-c t) takes about 1.2 s from the 0.15 m/s of the end of the pushes.
    let rest = peer
        .wait_for(WAIT, |s| {
            s.effectors[0].position[1] > start[1] + 0.1 && s.effectors[0].velocity[1] < 1e-7
        })
        .unwrap_or_else(|| panic!("the hand never came to rest\n{}", sim.log_text()));

    // Commands ignored: x and z never moved, bit for bit; every state says STATE_HOLDING.
    let mut all: Vec<&RobotState> = seen.iter().collect();
    all.push(&rest);
    for s in &all {
        let e = s.effectors[0];
        assert_eq!(
            [e.position[0], e.position[2]],
            [start[0], start[2]],
            "{s:?}"
        );
        assert_eq!([e.velocity[0], e.velocity[2]], [0.0, 0.0], "{s:?}");
        assert!(holding(s), "{s:?}");
    }
    // Smooth: y never goes back, and no faster than the firmest push's terminal speed F / (m c).
    for pair in all.windows(2) {
        let (a, b) = (pair[0].effectors[0], pair[1].effectors[0]);
        assert!(b.position[1] >= a.position[1], "{a:?} then {b:?}");
        assert!(
            b.velocity[1] >= 0.0 && b.velocity[1] <= 3.0 / (mass * c) + 1e-12,
            "{b:?}"
        );
    }
    let top_speed = seen
        .iter()
        .map(|s| s.effectors[0].velocity[1])
        .fold(0.0, f64::max);
    assert!(
        top_speed > 0.1,
        "the pushes never moved the hand: {top_speed}"
    );
    // The physics: F T / (m c), within 1e-6 m (what is left to coast is under 1e-8 m).
    let y = rest.effectors[0].position[1];
    assert!(
        (y - expected_y).abs() < 1e-6,
        "at rest at y = {y}, expected {expected_y}"
    );

    let stats = stats_at_exit(&mut sim, WAIT);
    assert_eq!(stats["teach"], true, "{stats}");
    assert_eq!(stats["pushes"], 3, "{stats}");
    // The commands were read and judged as usual, then ignored.
    assert!(stats["commands_received"].as_u64() > Some(500), "{stats}");
    assert!(stats["ignored_commands"].as_u64() > Some(500), "{stats}");
    assert_eq!(stats["limited_periods"], 0, "{stats}");
    assert_eq!(stats["held_periods"], stats["periods"], "{stats}");
    assert_no_failures(&stats);
    let final_y = stats["effectors"][0]["position"][1].as_f64().unwrap();
    assert!((final_y - expected_y).abs() < 1e-6, "{stats}");
    let log = sim.log_text();
    assert_eq!(log.matches("teach mode:").count(), 1, "{log}");
}

/// Every sample received on a subscription, with the test's clocks at its arrival.
struct Received {
    at: Instant,
    unix_ns: u64,
    sample: Sample,
}

type Inbox = Arc<Mutex<Vec<Received>>>;

/// Subscribes `session` to `key` (a key expression), keeping every sample.
async fn collect(session: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Inbox) {
    let inbox: Inbox = Arc::default();
    let sink = Arc::clone(&inbox);
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            let received = Received {
                at: Instant::now(),
                unix_ns: unix_ns(),
                sample,
            };
            sink.lock().unwrap().push(received);
        })
        .await
        .expect("a subscriber");
    (subscriber, inbox)
}

/// The samples of `inbox` on `key`, decoded, with their arrival times.
fn poses_on(inbox: &Inbox, key: &str) -> Vec<(Instant, u64, FramePose)> {
    inbox
        .lock()
        .unwrap()
        .iter()
        .filter(|r| r.sample.key_expr().as_str() == key)
        .map(|r| {
            assert_eq!(r.sample.encoding().to_string(), encoding_of::<FramePose>());
            let pose = decode_payload(Some(r.sample.encoding()), Some(r.sample.payload()))
                .unwrap_or_else(|e| panic!("a pose on {key}: {e}"));
            (r.at, r.unix_ns, pose)
        })
        .collect()
}

/// A hub (a listening session on a free loopback port) keeping every sample on `subscribed`,
/// and joint-sim connected to it under zenoh prefix `zenoh_prefix`, with `extra`.
struct Hub {
    session: zenoh::Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    inbox: Inbox,
    sim: skillspring_test_support::Process,
}

async fn connected_joint_sim(
    (prefix, robot, dir): (&str, &str, &std::path::Path),
    zenoh_prefix: &str,
    subscribed: &str,
    extra: &[&str],
) -> Hub {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let hub = listening_session(&endpoint).await;
    let (_subscriber, inbox) = collect(&hub, subscribed).await;
    let zenoh = ["--connect", &endpoint, "--prefix", zenoh_prefix];
    let sim = joint_sim(
        prefix,
        robot,
        dir.join("sim.log"),
        &[&zenoh[..], extra].concat(),
    );
    Hub {
        session: hub,
        _subscriber,
        inbox,
        sim,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn effector_poses_arrive_at_the_pose_rate_stamped_with_their_measurement_time() {
    let (prefix, robot, dir) = per_test("poses");
    // Effector 1 pushed 10 N up for 0.2 s, at c = 50/s: it rests 4 cm higher within 0.6 s.
    let script = dir.join("push.json");
    std::fs::write(
        &script,
        r#"[{"t": 0.1, "effector": 1, "force": [0, 0, 10], "duration": 0.2}]"#,
    )
    .unwrap();
    let peer = Peer::new(&prefix, &robot, true);
    let mut hub = connected_joint_sim(
        (&prefix, &robot, &dir),
        "zp",
        &format!("zp/joint/{robot}/effector/*"),
        &[
            "--effectors",
            "2",
            "--start",
            "0.1,0.2,0.3",
            "--start",
            "-0.4,0.5,0.6",
            // Effector 1's wrist half a turn about z: its frame's A says so.
            "--orientation",
            "0,0,0,1",
            "--orientation",
            "0,0,1,0",
            "--teach",
            "--teach-damping",
            "50",
            "--pose-rate",
            "100",
            "--script",
            script.to_str().unwrap(),
        ],
    )
    .await;
    let keys = [0, 1].map(|n| format!("zp/joint/{robot}/effector/{n}"));
    let deadline = Instant::now() + WAIT;
    while keys.iter().any(|k| poses_on(&hub.inbox, k).is_empty()) {
        assert!(
            Instant::now() < deadline,
            "no poses within {WAIT:?}\n{}",
            hub.sim.log_text()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // 2 s at 100 Hz: 200 per effector expected; 30 % to 150 % of that passes on a busy host.
    let window = (Instant::now(), Duration::from_secs(2));
    tokio::time::sleep(window.1).await;
    let window_end = window.0 + window.1;
    for key in &keys {
        let poses = poses_on(&hub.inbox, key);
        let counted = poses
            .iter()
            .filter(|(at, _, _)| *at >= window.0 && *at < window_end)
            .count();
        assert!(
            (60..=300).contains(&counted),
            "{counted} poses on {key} in 2 s"
        );
        for pair in poses.windows(2) {
            let (a, b) = (&pair[0].2, &pair[1].2);
            assert!(b.captured_ns > a.captured_ns, "{key}: {a:?} then {b:?}");
        }
        let a = if key.ends_with("/1") {
            [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0]
        } else {
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        };
        for (_, arrived_ns, pose) in &poses {
            assert!(
                pose.a.iter().zip(a).all(|(x, y)| (x - y).abs() < 1e-12),
                "{key}: {pose:?}"
            );
            assert_eq!(pose.b.len(), 3, "{key}: {pose:?}");
            // Measured before it arrived, and less than a second before.
            assert!(
                pose.captured_ns <= *arrived_ns && arrived_ns - pose.captured_ns < 1_000_000_000,
                "{key}: captured at {}, arrived at {arrived_ns}",
                pose.captured_ns
            );
        }
    }

    // At rest (the push long over: |v| below 1e-12 m/s), the poses are the states' positions.
    let rest = peer
        .wait_for(WAIT, |s| {
            s.effectors[1].position[2] > 0.63
                && s.effectors[..2]
                    .iter()
                    .all(|e| e.velocity.iter().all(|v| v.abs() < 1e-12))
        })
        .unwrap_or_else(|| panic!("the hand never came to rest\n{}", hub.sim.log_text()));
    let asked_at = Instant::now();
    let deadline = asked_at + WAIT;
    let latest = loop {
        let latest = keys.clone().map(|k| poses_on(&hub.inbox, &k).pop());
        if latest
            .iter()
            .all(|p| p.as_ref().is_some_and(|p| p.0 > asked_at))
        {
            break latest.map(|p| p.unwrap().2);
        }
        assert!(
            Instant::now() < deadline,
            "no poses after the hand came to rest"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    // The moved hand, where its push put it: 0.6 + F T / (m c) = 0.64.
    let z = latest[1].b[2];
    assert!(
        (z - (0.6 + rest_displacement(impulse(10.0, 0.2), 1.0, 50.0))).abs() < 1e-9,
        "{z}"
    );
    for (n, pose) in latest.iter().enumerate() {
        for r in 0..3 {
            let state = rest.effectors[n].position[r];
            assert!(
                (pose.b[r] - state).abs() < 1e-9,
                "effector {n}: pose {:?}, state {:?}",
                pose.b,
                rest.effectors[n].position
            );
        }
    }
    assert_eq!(latest[0].b, [0.1, 0.2, 0.3]);

    let stats = stats_at_exit(&mut hub.sim, WAIT);
    for (n, pose) in latest.iter().enumerate() {
        let position = &stats["effectors"][n]["position"];
        for r in 0..3 {
            let last = position[r].as_f64().unwrap();
            assert!(
                (pose.b[r] - last).abs() < 1e-9,
                "effector {n}: {pose:?}, {stats}"
            );
        }
    }
    let log = hub.sim.log_text();
    assert!(log.contains("pose_put_errors=0"), "{log}");
    hub.session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pose_rate_of_0_publishes_no_poses() {
    let (prefix, robot, dir) = per_test("noposes");
    let _peer = Peer::new(&prefix, &robot, true);
    let mut hub = connected_joint_sim(
        (&prefix, &robot, &dir),
        "zq",
        &format!("zq/joint/{robot}/**"),
        &["--pose-rate", "0"],
    )
    .await;
    // Connected once its liveliness token is seen (declared after everything else it serves).
    let alive = format!("zq/alive/joint-sim/{robot}");
    let deadline = Instant::now() + WAIT;
    loop {
        let replies = hub
            .session
            .liveliness()
            .get(&alive)
            .timeout(Duration::from_secs(1))
            .await
            .expect("a liveliness query");
        if replies.recv_async().await.is_ok() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "joint-sim never connected\n{}",
            hub.sim.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // A second connected (100 poses per effector at the default rate): none.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let status = hub.sim.terminate(WAIT);
    assert!(status.expect("exits on SIGTERM").success());
    assert_eq!(
        hub.inbox.lock().unwrap().len(),
        0,
        "samples under zq/joint/{robot}"
    );
    let log = hub.sim.log_text();
    assert!(log.contains("pose_rate_hz=0"), "{log}");
    assert!(log.contains("poses_published=0"), "{log}");
    hub.session.close().await.unwrap();
}

#[test]
fn bad_pose_rates_and_teach_dampings_are_refused_at_start() {
    let (prefix, robot, _dir) = per_test("badflags");
    for (flags, message) in [
        (
            &["--pose-rate=-5"][..],
            "--pose-rate must be a finite number of Hz from 0 (no poses) to 1000, got -5",
        ),
        (&["--pose-rate", "1001"], "to 1000, got 1001"),
        (&["--pose-rate", "nan"], "got NaN"),
        (
            &["--teach", "--teach-damping", "0"],
            "--teach-damping must be positive",
        ),
        (&["--teach", "--teach-damping=-2"], "got -2"),
        // c dt = 1.5 at the default 1 kHz.
        (
            &["--teach", "--teach-damping", "1500"],
            "at most 1/period (1000 1/s)",
        ),
        // The bound follows the period: 100/s at 10 ms.
        (
            &["--teach", "--period-us", "10000", "--teach-damping", "150"],
            "(100 1/s)",
        ),
    ] {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_skillspring-joint-sim"))
            .args(["--iox-prefix", &prefix, "--robot", &robot, "--seconds", "1"])
            .args(flags)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("joint-sim starts");
        let output = wait_output(child, WAIT);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{flags:?}: {stderr}");
        assert!(stderr.contains(message), "{flags:?}: {stderr}");
        assert!(
            output.stdout.is_empty(),
            "{flags:?}: no statistics without a run"
        );
    }
}
