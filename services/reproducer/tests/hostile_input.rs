//! The reproducer as a process on loopback (its own zenoh key prefix, iceoryx2 prefix and robot
//! id), fed hostile input: an oversized and a garbage control query get typed error replies;
//! oversized, garbage and unknown-frame publications, and poses that are not frames (a NaN, a
//! singular A, no or a future capture time), truncated, length-claiming and random poses, are
//! dropped and counted; afterwards it still answers a valid Status query, and
//! it sums the drops up at exit. No joint side runs: the control queryable does not need the
//! loop to tick.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, Endpoints};
use skillspring_proto::wire::*;

mod support;
use support::*;

/// Random payloads sent on the bound frame's key.
const RANDOM_POSES: u64 = 8;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_gets_refused_and_the_reproducer_still_answers() {
    let tag = format!("rh{}", std::process::id());
    let (robot, zenoh_prefix, iox_prefix) = ("hostile", format!("{tag}z"), format!("{tag}_"));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // Multicast scouting is off in `Endpoints`' configuration: only this loopback link.
    let session = Endpoints {
        mode: Some("peer".into()),
        listen: vec![endpoint.clone()],
        ..Default::default()
    }
    .open()
    .await
    .expect("the test's zenoh session");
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
        .args(["--connect", &endpoint, "--max-model-bytes", "2048"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("a log file"))
        .spawn()
        .expect("start skillspring-reproducer");
    let mut reproducer = Reproducer { child, log };
    let keys = Keys::new(&zenoh_prefix).unwrap();
    let key = keys.reproducer_control(robot);

    // Answering (bounded: the session may still be connecting).
    let deadline = Instant::now() + WAIT;
    let first = loop {
        if let Some(reply) = control(&session, &key, status_query()).await {
            break reply.expect("a status");
        }
        assert!(
            Instant::now() < deadline,
            "no status from the reproducer\n{}",
            reproducer.log_text()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!((first.robot.as_str(), first.model_version), (robot, 0));

    // An oversized control query: refused on its size, unread.
    let e = control(&session, &key, vec![0xAB; 5000])
        .await
        .expect("a reply")
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::TooLarge, "{e:?}");
    assert!(e.message.contains("limit of 4096 bytes"), "{e:?}");
    // Garbage with the right encoding.
    let e = control(&session, &key, vec![0xFF; 64])
        .await
        .expect("a reply")
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::BadRequest, "{e:?}");

    // Publications: an oversized and a garbage model, an oversized and a garbage pose, a NaN
    // and a singular pose for the bound frame, and poses for 20 frames nobody follows; then a
    // good one for the bound frame, which is taken.
    let model_key = keys.model("reach");
    put(
        &session,
        &model_key,
        vec![0; 3000],
        encoding::<ModelMessage>(),
    )
    .await;
    put(
        &session,
        &model_key,
        vec![0xFF; 100],
        encoding::<ModelMessage>(),
    )
    .await;
    let goal = keys.frame("reach", "goal");
    put(&session, &goal, vec![0; 2000], encoding::<FramePose>()).await;
    put(&session, &goal, vec![0xFF; 50], encoding::<FramePose>()).await;
    for (a, b) in [
        (
            [1.0, 0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0],
            [0.1, 0.2, 0.3],
        ),
        (
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0],
            [0.1, 0.2, 0.3],
        ),
    ] {
        let bad = encode(&FramePose {
            a: a.to_vec(),
            b: b.to_vec(),
            captured_ns: unix_ns(),
        });
        put(&session, &goal, bad, encoding::<FramePose>()).await;
    }
    let pose = encode(&FramePose {
        a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        b: vec![0.1, 0.2, 0.3],
        captured_ns: unix_ns(),
    });
    // FramePose/2 attacks: the good pose truncated (its capture time cut), a claimed length of
    // 2^60 numbers, random bytes (seeded); a capture time of 0 and one 10 s in the future
    // (beyond the clock tolerance); the good pose on another skill's key (not ours: ignored,
    // counted nowhere).
    put(
        &session,
        &goal,
        pose[..pose.len() - 8].to_vec(),
        encoding::<FramePose>(),
    )
    .await;
    let mut claim = pose.clone();
    claim[..8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    put(&session, &goal, claim, encoding::<FramePose>()).await;
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    for k in 0..RANDOM_POSES {
        let bytes: Vec<u8> = (0..40 + 20 * k)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                seed as u8
            })
            .collect();
        put(&session, &goal, bytes, encoding::<FramePose>()).await;
    }
    for captured_ns in [0, unix_ns() + 10_000_000_000] {
        let stamped = encode(&FramePose {
            a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            b: vec![0.1, 0.2, 0.3],
            captured_ns,
        });
        put(&session, &goal, stamped, encoding::<FramePose>()).await;
    }
    put(
        &session,
        &keys.frame("other-skill", "goal"),
        pose.clone(),
        encoding::<FramePose>(),
    )
    .await;
    for k in 0..20 {
        let frame = keys.frame("reach", &format!("made-up-{k}"));
        put(&session, &frame, pose.clone(), encoding::<FramePose>()).await;
    }
    put(&session, &goal, pose, encoding::<FramePose>()).await;

    // Still answering, after all of it (queries and publications share the one link, in
    // order).
    let after = control(&session, &key, status_query())
        .await
        .expect("a status after the hostile input")
        .expect("a status");
    assert_eq!(after.robot, robot);
    // The four poses that decoded but are not frames (NaN, singular, no and a future capture
    // time), counted in the status.
    assert_eq!(after.refused_poses, 4, "{after:?}");
    // Start and Stop wait for ticks that never come (no joint side): still answered.
    for command in [ControlCommand::Start, ControlCommand::Stop] {
        let body = encode(&ReproducerControl {
            command,
            time_scale: 1.0,
            skill: String::new(),
        });
        let st = control(&session, &key, body)
            .await
            .expect("a reply")
            .expect("a status");
        assert_eq!(st.running, command == ControlCommand::Start, "{st:?}");
    }

    assert!(reproducer.terminate(), "{}", reproducer.log_text());
    let log = reproducer.log_text();
    // Oversized: the control query, the model and the pose; the made-up frames; invalid: the
    // NaN and the singular pose (refused before they reach the loop's pose slot).
    for (name, expected) in [
        ("dropped_oversized", 3),
        ("dropped_unknown_frames", 20),
        ("dropped_invalid", 4),
        ("refused_in_loop", 0),
    ] {
        assert_eq!(logged_count(&log, name), Some(expected), "{name}\n{log}");
    }
    // The garbage control query, model and pose: refused by the decoder, or (a decoder that
    // believes a claimed length) a caught panic, a counted drop all the same.
    let garbage = ["dropped_undecodable", "dropped_panics"]
        .map(|name| logged_count(&log, name).unwrap_or_else(|| panic!("{name}\n{log}")));
    // ... and the truncated pose, the length claim and the random poses.
    assert_eq!(garbage.iter().sum::<u64>(), 3 + 2 + RANDOM_POSES, "{log}");
    let _ = std::fs::remove_file(&reproducer.log);
    session.close().await.unwrap();
}
