//! `skill replay` over zenoh on loopback: a log of FramePose samples at 50 Hz, written here with
//! the `mcap` crate in `skill record`'s layout, arrives on its key with its encoding, in order,
//! at the paced speed, its capture times shifted by one offset (or kept); a SIGTERM ends it
//! cleanly; a corrupt log is one line of error naming the file.

mod common;

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use skillspring_proto::wire::{self, FramePose};
use skillspring_test_support::{binary, sigterm, wait_output};

use common::{
    free_port, on_loopback, one_line_error, s, scratch, skill, spawn_skill, stderr, stdout,
};

const KEY: &str = "skill/poses/box";
/// Log time of the first sample: 2026-01-01, UNIX ns.
const T0: u64 = 1_767_225_600_000_000_000;
const PERIOD_NS: u64 = 20_000_000;

/// The capture time of sample i: 3 ms before it was received, plus a jitter, so that the
/// differences are not all equal.
fn captured(i: u64) -> u64 {
    T0 + i * PERIOD_NS - 3_000_000 - (i * 7919) % 1000
}

/// `count` FramePose samples on `KEY` at 50 Hz, in `skill record`'s layout (`mcap_log`).
fn write_log(path: &Path, count: u64) {
    let file = std::fs::File::create(path).unwrap();
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .create(BufWriter::new(file))
        .unwrap();
    let schema = writer
        .add_schema(
            "skillspring/FramePose/2",
            "skillspring-wire",
            b"skillspring/FramePose/2",
        )
        .unwrap();
    let metadata: BTreeMap<String, String> = [
        ("zenoh_encoding".into(), wire::encoding_of::<FramePose>()),
        ("attachment".into(), "none".into()),
    ]
    .into_iter()
    .collect();
    let channel = writer
        .add_channel(schema, KEY, "skillspring-wire", &metadata)
        .unwrap();
    for i in 0..count {
        let pose = FramePose {
            a: vec![1.0, 0.0, 0.0, 1.0],
            b: vec![i as f64, 0.5],
            captured_ns: captured(i),
        };
        let log_time = T0 + i * PERIOD_NS;
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence: i as u32,
                    log_time,
                    publish_time: log_time,
                },
                &wire::encode(&pose),
            )
            .unwrap();
    }
    writer.finish().unwrap();
}

/// One sample as the test received it.
struct Arrival {
    at: Instant,
    key: String,
    encoding: String,
    pose: FramePose,
}

/// Runs `skill replay LOG EXTRA...` against a session listening on a free loopback port and
/// collects what arrives on `skill/poses/**` (at most `expected` samples, within 20 s), then
/// the command's output.
fn replay(log: &Path, extra: &[&str], expected: usize) -> (Vec<Arrival>, std::process::Output) {
    on_loopback(|endpoint, listener| async move {
        let subscriber = listener
            .declare_subscriber("skill/poses/**")
            .with(zenoh::handlers::FifoChannel::new(4096))
            .await
            .unwrap();
        let mut args = vec!["replay", s(log), "--connect", &endpoint];
        args.extend(extra);
        let child = spawn_skill(&args);
        let mut arrivals = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        while arrivals.len() < expected && Instant::now() < deadline {
            let Ok(Ok(sample)) =
                tokio::time::timeout(Duration::from_secs(5), subscriber.recv_async()).await
            else {
                break;
            };
            let encoding = sample.encoding().to_string();
            let pose = wire::decode(&encoding, &sample.payload().to_bytes()).unwrap();
            arrivals.push(Arrival {
                at: Instant::now(),
                key: sample.key_expr().to_string(),
                encoding,
                pose,
            });
        }
        let output =
            tokio::task::spawn_blocking(move || wait_output(child, Duration::from_secs(20)))
                .await
                .unwrap();
        (arrivals, output)
    })
}

fn assert_in_order_on_the_key(arrivals: &[Arrival], count: usize) {
    assert_eq!(arrivals.len(), count);
    for (i, a) in arrivals.iter().enumerate() {
        assert_eq!(a.key, KEY);
        assert_eq!(
            a.encoding,
            "application/octet-stream;skillspring/FramePose/2"
        );
        assert_eq!(a.pose.b, vec![i as f64, 0.5], "sample {i} out of order");
        assert_eq!(a.pose.a, vec![1.0, 0.0, 0.0, 1.0]);
    }
}

#[test]
fn replay_sends_every_sample_at_the_paced_speed_with_shifted_capture_times() {
    let dir = scratch("replay-shifted");
    let log = dir.join("raw.mcap");
    write_log(&log, 50);
    let wall_before = wire::unix_ns();
    let (arrivals, output) = replay(&log, &["--speed", "2"], 50);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        stdout(&output).contains("replayed 50 of 50 samples"),
        "{}",
        stdout(&output)
    );
    assert!(
        stdout(&output).contains("skill/poses/box 50"),
        "{}",
        stdout(&output)
    );
    assert_in_order_on_the_key(&arrivals, 50);

    // 49 periods of 20 ms at twice the speed: 0.49 s (a wide band: the host's timing is not ours).
    let span = arrivals[49].at - arrivals[0].at;
    assert!(
        span > Duration::from_millis(300) && span < Duration::from_millis(1500),
        "{span:?}"
    );

    // One offset for all, differences kept to the nanosecond.
    let offset = arrivals[0].pose.captured_ns as i128 - captured(0) as i128;
    for (i, a) in arrivals.iter().enumerate() {
        assert_eq!(
            a.pose.captured_ns as i128 - captured(i as u64) as i128,
            offset,
            "sample {i}"
        );
    }
    // The offset is replay start - T0: the first pose is as old (3 ms) as when it was logged.
    let first = arrivals[0].pose.captured_ns;
    assert!(
        first > wall_before && first < wire::unix_ns(),
        "the first pose was captured at {first}, the replay ran from {wall_before}"
    );
}

#[test]
fn replay_keeps_the_stamps_when_told() {
    let dir = scratch("replay-kept");
    let log = dir.join("raw.mcap");
    write_log(&log, 20);
    let (arrivals, output) = replay(&log, &["--speed", "10", "--keep-stamps"], 20);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_in_order_on_the_key(&arrivals, 20);
    for (i, a) in arrivals.iter().enumerate() {
        assert_eq!(a.pose.captured_ns, captured(i as u64), "sample {i}");
    }
}

#[test]
fn replay_moves_keys_to_another_prefix() {
    let dir = scratch("replay-prefix");
    let log = dir.join("raw.mcap");
    write_log(&log, 5);
    let (arrivals, output) = replay(
        &log,
        &[
            "--speed",
            "10",
            "--key-prefix-from",
            "skill/poses",
            "--key-prefix-to",
            "skill/poses/replayed",
        ],
        5,
    );
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(arrivals.len(), 5);
    assert!(arrivals.iter().all(|a| a.key == "skill/poses/replayed/box"));
}

#[test]
fn replay_ends_cleanly_on_sigterm() {
    let dir = scratch("replay-sigterm");
    let log = dir.join("raw.mcap");
    // 20 s of samples; nobody listens, so the replay starts after its 0.2 s wait.
    write_log(&log, 1000);
    let child = Command::new(binary("skill"))
        .args([
            "replay",
            s(&log),
            "--connect",
            &format!("tcp/127.0.0.1:{}", free_port()),
            "--timeout",
            "0.2",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    sigterm(&child);
    let started = Instant::now();
    let output = wait_output(child, Duration::from_secs(10));
    assert!(started.elapsed() < Duration::from_secs(5));
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        stdout(&output).starts_with("interrupted: replayed "),
        "{}",
        stdout(&output)
    );
}

#[test]
fn replay_of_a_corrupt_log_is_one_line_naming_the_file() {
    let dir = scratch("replay-corrupt");
    let whole = dir.join("raw.mcap");
    write_log(&whole, 10);
    let bytes = std::fs::read(&whole).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let garbage = dir.join("garbage.mcap");
    std::fs::write(&garbage, b"not an mcap file at all").unwrap();
    for file in [&cut, &garbage, &dir.join("missing.mcap")] {
        // Nobody listens there: the log is refused before any session opens.
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let out = skill(&["replay", s(file), "--connect", &endpoint]);
        let line = one_line_error(&out);
        assert!(line.contains(s(file)), "{line}");
    }
    let out = skill(&["replay", s(&whole), "--speed", "0"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("speed"), "{}", stderr(&out));
}
