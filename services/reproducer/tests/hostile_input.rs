//! The reproducer as a process on loopback (its own zenoh key prefix, iceoryx2 prefix and robot
//! id), fed hostile input: an oversized and a garbage control query get typed error replies;
//! oversized, garbage and unknown-frame publications, and poses that are not frames (a NaN, a
//! singular A, no or a future capture time), truncated, length-claiming and random poses, are
//! dropped and counted; afterwards it still answers a valid Status query, and
//! it sums the drops up at exit. No joint side runs: the control queryable does not need the
//! loop to tick.

use skillspring_ingest::ros2;
use skillspring_proto::link::encoding;
use skillspring_proto::wire::*;
use skillspring_test_support::session::control_request;

mod support;
use skillspring_test_support::{logged_count, Process};
use support::*;

/// Random payloads sent on the bound frame's key.
const RANDOM_POSES: u64 = 8;

const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// A pose of the goal at (0.1, 0.2, 0.3) with rotation `a` (row-major), captured at `captured_ns`.
fn pose_at(a: [f64; 9], captured_ns: u64) -> Vec<u8> {
    encode(&FramePose {
        a: a.to_vec(),
        b: vec![0.1, 0.2, 0.3],
        captured_ns,
    })
}

/// The status after hostile input (it is still answered), of `robot`, with the poses it
/// refused. The loop counts a refused pose at its next tick after the pose arrives: the count
/// is awaited (up to 5 s), never passed.
async fn still_answering(session: &zenoh::Session, key: &str, robot: &str, refused_poses: u64) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        let after = control(session, key, status_query())
            .await
            .expect("a status after the hostile input")
            .expect("a status");
        assert_eq!(after.robot, robot);
        assert!(after.refused_poses <= refused_poses, "{after:?}");
        if after.refused_poses == refused_poses {
            return;
        }
        assert!(std::time::Instant::now() < deadline, "{after:?}");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// Stops the reproducer (it must end cleanly) and checks the counts of its exit line, each
/// logged; returns its log.
fn stop_with_counts<const N: usize>(reproducer: &mut Process, counts: [(&str, u64); N]) -> String {
    assert!(
        reproducer.terminates_cleanly(WAIT),
        "{}",
        reproducer.log_text()
    );
    let log = reproducer.log_text();
    for (name, expected) in counts {
        assert_eq!(logged_count(&log, name), Some(expected), "{name}\n{log}");
    }
    log
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_gets_refused_and_the_reproducer_still_answers() {
    let tag = format!("rh{}", std::process::id());
    let robot = "hostile";
    let (mut live, first) =
        LiveReproducer::start(&tag, robot, &["--max-model-bytes", "2048"]).await;
    let first = first.expect("a status");
    let (session, keys, key) = (&live.session, &live.keys, &live.key);
    let reproducer = &mut live.process;
    assert_eq!((first.robot.as_str(), first.model_version), (robot, 0));

    // An oversized control query: refused on its size, unread.
    let e = control(session, key, vec![0xAB; 5000])
        .await
        .expect("a reply")
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::TooLarge, "{e:?}");
    assert!(e.message.contains("limit of 4096 bytes"), "{e:?}");
    // Garbage with the right encoding.
    let e = control(session, key, vec![0xFF; 64])
        .await
        .expect("a reply")
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::BadRequest, "{e:?}");

    // Publications: an oversized and a garbage model, an oversized and a garbage pose, a NaN
    // and a singular pose for the bound frame, and poses for 20 frames nobody follows; then a
    // good one for the bound frame, which is taken.
    let model_key = keys.model("reach");
    for garbage in [vec![0; 3000], vec![0xFF; 100]] {
        put(session, &model_key, garbage, encoding::<ModelMessage>()).await;
    }
    let goal = keys.frame("reach", "goal");
    let put_goal = |bytes| put(session, &goal, bytes, encoding::<FramePose>());
    put_goal(vec![0; 2000]).await;
    put_goal(vec![0xFF; 50]).await;
    for a in [
        [1.0, 0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0],
    ] {
        put_goal(pose_at(a, unix_ns())).await;
    }
    let pose = pose_at(IDENTITY, unix_ns());
    // FramePose/2 attacks: the good pose truncated (its capture time cut), a claimed length of
    // 2^60 numbers, random bytes (seeded); a capture time of 0 and one 10 s in the future
    // (beyond the clock tolerance); the good pose on another skill's key (not ours: ignored,
    // counted nowhere).
    put_goal(pose[..pose.len() - 8].to_vec()).await;
    let mut claim = pose.clone();
    claim[..8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    put_goal(claim).await;
    let mut rng = skillspring_model::rng::Rng::seed(0x2545_F491_4F6C_DD1D);
    for k in 0..RANDOM_POSES {
        let bytes = rng.bytes(40 + 20 * k as usize);
        put_goal(bytes).await;
    }
    for captured_ns in [0, unix_ns() + 10_000_000_000] {
        put_goal(pose_at(IDENTITY, captured_ns)).await;
    }
    put(
        session,
        &keys.frame("other-skill", "goal"),
        pose.clone(),
        encoding::<FramePose>(),
    )
    .await;
    for k in 0..20 {
        let frame = keys.frame("reach", &format!("made-up-{k}"));
        put(session, &frame, pose.clone(), encoding::<FramePose>()).await;
    }
    put_goal(pose).await;

    // Still answering, after all of it (queries and publications share the one link, in
    // order).
    // The four poses that decoded but are not frames (NaN, singular, no and a future capture
    // time), counted in the status.
    still_answering(session, key, robot, 4).await;
    // Without a model a Start is refused (not kept for later), and still answered; a Stop
    // waits for ticks that never come (no joint side): still answered.
    let start = encode(&control_request(ControlCommand::Start, 1.0, ""));
    let refused = control(session, key, start).await.expect("a reply");
    assert!(
        matches!(&refused, Err(e) if e.code == ErrorCode::Conflict && e.message.contains("no model yet")),
        "{refused:?}"
    );
    let stop = encode(&control_request(ControlCommand::Stop, 1.0, ""));
    let st = control(session, key, stop)
        .await
        .expect("a reply")
        .expect("a status");
    assert!(!st.running, "{st:?}");

    // Oversized: the control query, the model and the pose; the made-up frames; invalid: the
    // NaN and the singular pose (refused before they reach the loop's pose slot).
    let log = stop_with_counts(
        reproducer,
        [
            ("dropped_oversized", 3),
            ("dropped_unknown_frames", 20),
            ("dropped_invalid", 4),
            ("refused_in_loop", 0),
        ],
    );
    // The garbage control query, model and pose: refused by the decoder, or (a decoder that
    // believes a claimed length) a caught panic, a counted drop all the same.
    let garbage = ["dropped_undecodable", "dropped_panics"]
        .map(|name| logged_count(&log, name).unwrap_or_else(|| panic!("{name}\n{log}")));
    // ... and the truncated pose, the length claim and the random poses.
    assert_eq!(garbage.iter().sum::<u64>(), 3 + 2 + RANDOM_POSES, "{log}");
    let _ = std::fs::remove_file(&reproducer.log);
    session.close().await.unwrap();
}

/// A ROS 2 `PoseStamped` of the tray at (0.4, 0, 0.3), stamped now.
fn tray_pose(position: [f64; 3], orientation: [f64; 4]) -> Vec<u8> {
    ros2::encode_pose_stamped(&ros2::StampedPose {
        position,
        orientation,
        stamp_ns: unix_ns(),
        frame_id: "world".into(),
    })
}

/// Frames bound to pose sources (`ros2:` and `stream:`) fed hostile samples: each is refused
/// and counted by its reason (the good samples after them are not), and the reproducer still
/// answers.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_source_samples_get_refused_and_counted() {
    let tag = format!("rs{}", std::process::id());
    let robot = "hostile-sources";
    let bindings = [
        "--frame",
        "tray=ros2:/lab/tray",
        "--frame",
        "cup=stream:cup",
    ];
    let (mut live, first) = LiveReproducer::start(&tag, robot, &bindings).await;
    first.expect("a status");
    let (session, keys, key) = (&live.session, &live.keys, &live.key);
    let reproducer = &mut live.process;

    let tray = ros2::data_key(0, "/lab/tray", ros2::Ros2Type::PoseStamped).unwrap();
    let cdr = zenoh::bytes::Encoding::default;
    let good = tray_pose([0.4, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]);
    // Oversized (past ros2::MAX_PAYLOAD): refused on its size, undecoded.
    put(session, &tray, vec![0; ros2::MAX_PAYLOAD + 1], cdr()).await;
    // Undecodable: the good message cut at 5 offsets; a frame_id claiming 2^31 bytes; an
    // XCDR2 encapsulation header; a NaN position; a quaternion of norm 2; a message on the
    // topic's key of a type no source reads.
    let mut ros2_bad: Vec<Vec<u8>> = [3, 8, 14, 30, good.len() - 1]
        .iter()
        .map(|&n| good[..n].to_vec())
        .collect();
    let mut claim = good.clone();
    claim[12..16].copy_from_slice(&(1u32 << 31).to_le_bytes());
    ros2_bad.push(claim);
    let mut xcdr2 = good.clone();
    xcdr2[..2].copy_from_slice(&[0x00, 0x07]);
    ros2_bad.push(xcdr2);
    ros2_bad.push(tray_pose([f64::NAN, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]));
    ros2_bad.push(tray_pose([0.4, 0.0, 0.3], [0.0, 0.0, 0.0, 2.0]));
    let ros2_undecodable = ros2_bad.len() as u64 + 1;
    for bytes in ros2_bad {
        put(session, &tray, bytes, cdr()).await;
    }
    let other_type = tray.replace("PoseStamped_", "String_");
    assert_ne!(other_type, tray);
    put(session, &other_type, good.clone(), cdr()).await;

    // The stream source: garbage and a NaN (undecodable), a singular A and a future capture
    // time (decoded, refused as frames).
    let cup = keys.pose("cup");
    let pose_enc = encoding::<FramePose>;
    put(session, &cup, vec![0xFF; 50], pose_enc()).await;
    let mut nan = IDENTITY;
    nan[4] = f64::NAN;
    put(session, &cup, pose_at(nan, unix_ns()), pose_enc()).await;
    let singular = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0];
    put(session, &cup, pose_at(singular, unix_ns()), pose_enc()).await;
    put(
        session,
        &cup,
        pose_at(IDENTITY, unix_ns() + 10_000_000_000),
        pose_enc(),
    )
    .await;
    // Good samples on both: taken.
    put(session, &tray, good, cdr()).await;
    put(session, &cup, pose_at(IDENTITY, unix_ns()), pose_enc()).await;

    still_answering(session, key, robot, 2).await;
    stop_with_counts(
        reproducer,
        [
            ("dropped_oversized", 1),
            ("dropped_undecodable", ros2_undecodable + 2),
            ("dropped_invalid", 2),
            ("dropped_panics", 0),
        ],
    );
    let _ = std::fs::remove_file(&reproducer.log);
    session.close().await.unwrap();
}
