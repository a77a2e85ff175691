//! `skill record --orientation` from a replayed MCAP log on loopback: a hand whose FramePose
//! turns about a tilted axis at 1 rad/s (its position's x is its time, s) is recorded with
//! `skill replay` sending the log; the demo's `q` holds unit quaternions matching the source
//! poses at every tick (read at the tick's time, which x gives), and the JSON says so. Without
//! the flag (the same log again) the demo has no q; `--append` to a file whose demos differ is
//! refused before recording.

mod common;

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use serde_json::Value;
use skillspring_ingest::mcap_log::{LoggedSample, McapLog};
use skillspring_proto::files::{Demo, DemosFile};
use skillspring_proto::quat::{angular_error, exp, rotation_matrix};
use skillspring_proto::wire::{self, FramePose};
use skillspring_test_support::wait_output;

use common::{free_port, on_loopback, one_line_error, s, scratch, spawn_skill, stdout_json};

const KEY: &str = "skill/poses/turninghand";
/// Log time of the first sample: 2026-01-01, UNIX ns.
const T0: u64 = 1_767_225_600_000_000_000;
const PERIOD_NS: u64 = 20_000_000;
const SAMPLES: u64 = 100;
/// The axis the hand turns about, at 1 rad/s.
const AXIS: [f64; 3] = [1.0 / 3.0, 2.0 / 3.0, -2.0 / 3.0];

/// The hand's orientation `t` seconds after its first sample.
fn turned(t: f64) -> [f64; 4] {
    exp(AXIS.map(|a| a * t / 2.0))
}

/// SAMPLES FramePose samples on KEY at 50 Hz, logged by the recorder's own MCAP writer: at
/// t s the hand is at (t, 0.5, 0.2), turned by `turned(t)`.
fn write_log(path: &Path) {
    let mut log = McapLog::create(path).unwrap();
    for i in 0..SAMPLES {
        let t = (i * PERIOD_NS) as f64 * 1e-9;
        let pose = FramePose {
            a: rotation_matrix(turned(t)).to_vec(),
            b: vec![t, 0.5, 0.2],
            captured_ns: T0 + i * PERIOD_NS - 3_000_000,
        };
        log.write(&LoggedSample {
            key: KEY.into(),
            encoding: wire::encoding_of::<FramePose>(),
            payload: wire::encode(&pose),
            attachment: None,
            log_time_ns: T0 + i * PERIOD_NS,
            publish_time_ns: T0 + i * PERIOD_NS,
        })
        .unwrap();
    }
    log.finish().unwrap();
}

/// `skill record --json EXTRA...` and `skill replay LOG` on one listening session on loopback
/// (the replay waits for the recorder's subscriber); the recorder's output.
fn record_replayed(log: &Path, extra: &[&str]) -> Output {
    on_loopback(|endpoint, _listener| async move {
        let mut args = vec![
            "record",
            "--json",
            "--hand",
            "stream:turninghand",
            "--frame",
            "table=fixed:0.4,0,0.3",
            "--seconds",
            "7",
            "--rate",
            "100",
            "--connect",
            &endpoint,
        ];
        args.extend(extra);
        let recorder = spawn_skill(&args);
        let replay = spawn_skill(&["replay", s(log), "--connect", &endpoint]);
        let (recorded, replayed) = tokio::task::spawn_blocking(move || {
            let recorded = wait_output(recorder, Duration::from_secs(30));
            (recorded, wait_output(replay, Duration::from_secs(30)))
        })
        .await
        .unwrap();
        assert!(replayed.status.success(), "{replayed:?}");
        recorded
    })
}

#[test]
fn a_replayed_hand_s_orientation_is_recorded_on_the_clock_when_asked() {
    let dir = scratch("record-orientation");
    let log = dir.join("turning.mcap");
    write_log(&log);
    let output = record_replayed(&log, &["--orientation"]);
    assert!(output.status.success(), "{output:?}");
    let json = stdout_json(&output);
    assert_eq!(json["error"], Value::Null, "{json}");
    assert_eq!(json["orientation"], true, "{json}");
    let demo: Demo = serde_json::from_value(json["demo"].clone()).unwrap();
    let q = demo.q.as_ref().expect("the demo carries q");
    assert_eq!(q.len(), demo.x.len());
    // Most of the 2 s log at 100 Hz (the replay starts once the recorder is subscribed).
    assert!(q.len() >= 150, "{} ticks", q.len());
    let mut worst: f64 = 0.0;
    for (k, (q, x)) in q.iter().zip(&demo.x).enumerate() {
        let size = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((size - 1.0).abs() < 1e-9, "tick {k}: |q| = {size}");
        // x is the tick's time on the log's clock, interpolated as q is slerped.
        let off = angular_error(turned(x[0]), [q[0], q[1], q[2], q[3]]);
        worst = worst.max(off.iter().map(|v| v * v).sum::<f64>().sqrt());
    }
    println!(
        "skill record --orientation from a replay: {} ticks, worst {worst:.1e} rad from the source",
        q.len()
    );
    assert!(
        worst < 1e-6,
        "q is {worst} rad from the source's orientation"
    );

    let output = record_replayed(&log, &[]);
    assert!(output.status.success(), "{output:?}");
    let json = stdout_json(&output);
    assert_eq!(json["orientation"], false, "{json}");
    let demo: Demo = serde_json::from_value(json["demo"].clone()).unwrap();
    assert_eq!(demo.q, None, "no q without --orientation");
}

#[test]
fn appending_with_and_without_orientation_is_refused_before_recording() {
    let dir = scratch("record-orientation-append");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let one = |q: bool| Demo {
        q: q.then(|| vec![vec![0.0, 0.0, 0.0, 1.0]; 2]),
        t: None,
        x: vec![vec![0.0; 3]; 2],
        dx: None,
        ddx: None,
        input: None,
        frames: vec![],
    };
    for (has_q, flags) in [(true, &[][..]), (false, &["--orientation"][..])] {
        let path = dir.join(format!("q-{has_q}.demos.json"));
        let file = DemosFile {
            dt: 0.01,
            frames: vec![],
            demos: vec![one(has_q)],
        };
        std::fs::write(&path, serde_json::to_string(&file).unwrap()).unwrap();
        let mut args = vec!["record", "--json", "--hand", "stream:x", "--seconds", "1"];
        args.extend(["-o", s(&path), "--append", "--connect", &endpoint]);
        args.extend(flags);
        let output = wait_output(spawn_skill(&args), Duration::from_secs(20));
        one_line_error(&output);
        let json = stdout_json(&output);
        let error = &json["error"];
        assert_eq!(error["kind"], "usage", "{json}");
        assert!(
            error["error"].as_str().unwrap().contains("--orientation"),
            "{json}"
        );
        assert_eq!(json["stopped"], Value::Null, "refused before recording");
    }
}
