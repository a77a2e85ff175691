//! `skill record --json` over zenoh on loopback: a FramePose stream published here (100 Hz,
//! its capture times the test's clock, one sample of another encoding among them) becomes one
//! JSON object on stdout (the demo as a demos file has it, what each source sent, how it
//! stopped) and the same demo in the -o file; a silent source and a refused flag are JSON
//! errors with their kind and exit code 2.

mod common;

use std::process::Output;
use std::time::{Duration, Instant};

use serde_json::Value;
use skillspring_proto::files::{Demo, DemosFile};
use skillspring_proto::link::{encoding, payload};
use skillspring_proto::wire::{unix_ns, FramePose};
use skillspring_test_support::wait_output;

use common::{on_loopback, one_line_error, s, scratch, spawn_skill, stdout_json};

/// Metres per second of the published hand along x.
const SPEED: f64 = 0.5;

/// `skill record --json EXTRA... --connect E` against a session listening on E that publishes
/// the hand on `skill/poses/<hand>` at 100 Hz (none if `hand` is None) until the command ends
/// (at most 20 s); its output and the JSON on its stdout.
fn record(hand: Option<&str>, extra: &[&str]) -> (Output, Value) {
    let output = on_loopback(|endpoint, listener| async move {
        let mut args = vec!["record", "--json", "--connect", &endpoint];
        args.extend(extra);
        let mut child = spawn_skill(&args);
        if let Some(hand) = hand {
            let publisher = listener
                .declare_publisher(format!("skill/poses/{hand}"))
                .encoding(encoding::<FramePose>())
                .await
                .unwrap();
            let (t0, deadline) = (unix_ns(), Instant::now() + Duration::from_secs(20));
            for n in 0u64.. {
                if child.try_wait().unwrap().is_some() || Instant::now() > deadline {
                    break;
                }
                let captured_ns = unix_ns();
                let x = (captured_ns - t0) as f64 * 1e-9 * SPEED;
                let pose = FramePose {
                    a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    b: vec![x, 0.2, 0.1],
                    captured_ns,
                };
                if n == 20 {
                    // Not a FramePose: refused, counted, and the recording goes on.
                    publisher
                        .put("not a pose")
                        .encoding("text/plain")
                        .await
                        .unwrap();
                }
                publisher.put(payload(&pose)).await.unwrap();
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        tokio::task::spawn_blocking(move || wait_output(child, Duration::from_secs(20)))
            .await
            .unwrap()
    });
    let json = stdout_json(&output);
    (output, json)
}

#[test]
fn a_recording_is_one_json_object_with_the_demo_and_each_source() {
    let dir = scratch("record-json");
    let out = dir.join("hand.demos.json");
    let (output, json) = record(
        Some("jsonhand"),
        &[
            "--hand",
            "stream:jsonhand",
            "--frame",
            "table=fixed:0.4,0,0.3",
            "--seconds",
            "1.5",
            "--rate",
            "50",
            "-o",
            s(&out),
        ],
    );
    assert!(output.status.success(), "{output:?}");
    assert_eq!(json["error"], Value::Null, "{json}");
    assert_eq!(json["stopped"], "seconds");
    assert_eq!(json["frames"], serde_json::json!(["table"]));
    assert_eq!(json["dt"], 0.02);
    assert_eq!(json["output"], s(&out));
    let seconds = json["seconds"].as_f64().unwrap();
    assert!((1.5..3.0).contains(&seconds), "{seconds}");
    // The demo as a demos file holds it, and the same one in the -o file.
    let demo: Demo = serde_json::from_value(json["demo"].clone()).unwrap();
    let file: DemosFile = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(file.demos, vec![demo.clone()]);
    let ticks = json["ticks"].as_u64().unwrap() as usize;
    assert_eq!(ticks, demo.x.len());
    assert!(ticks >= 25, "{ticks} ticks of 1.5 s at 50 Hz");
    // On the published line: x moves SPEED * dt a tick (within a micrometre), y and z still.
    for k in 1..ticks {
        let step = demo.x[k][0] - demo.x[k - 1][0];
        assert!((step - SPEED * 0.02).abs() < 1e-6, "tick {k}: {step}");
        assert_eq!(demo.x[k][1..], [0.2, 0.1]);
    }
    let tracks = json["tracks"].as_array().unwrap();
    assert_eq!(tracks.len(), 2);
    let (hand, table) = (&tracks[0], &tracks[1]);
    assert_eq!(
        (&hand["label"], &hand["source"], &hand["key"]),
        (
            &Value::from("hand"),
            &Value::from("stream:jsonhand"),
            &Value::from("skill/poses/jsonhand")
        )
    );
    let received = hand["received"].as_u64().unwrap();
    assert!(
        received as usize >= ticks / 2,
        "{received} for {ticks} ticks"
    );
    assert_eq!(hand["refused"], 1, "{hand}");
    assert!(
        hand["last_refusal"]
            .as_str()
            .unwrap()
            .contains("text/plain"),
        "{hand}"
    );
    assert_eq!(hand["overflowed"], false);
    assert_eq!(
        (&table["label"], &table["key"]),
        (&Value::from("frame table"), &Value::Null)
    );
    assert_eq!(table["received"], 0);
    println!(
        "skill record --json: {received} samples received, {ticks} ticks in {seconds:.2} s, {} bytes of JSON",
        output.stdout.len()
    );
}

#[test]
fn a_silent_source_is_a_json_error_naming_its_key() {
    let (output, json) = record(None, &["--hand", "stream:nobody", "--seconds", "0.3"]);
    let line = one_line_error(&output);
    let error = &json["error"];
    assert_eq!(error["kind"], "no_samples", "{json}");
    assert_eq!(error["key"], "skill/poses/nobody");
    assert_eq!(error["label"], "hand (stream:nobody)");
    assert_eq!(error["got"], 0);
    assert_eq!(line, format!("error: {}", error["error"].as_str().unwrap()));
    assert_eq!(json["demo"], Value::Null);
    assert_eq!(json["stopped"], "seconds", "it recorded, and nothing came");
    assert_eq!(json["tracks"][0]["received"], 0);
}

#[test]
fn a_refused_flag_is_a_usage_error_before_recording() {
    for (flags, words) in [
        (&["--rate", "0"][..], "rate"),
        (&["--frame", "box=mocap:x"][..], "mocap"),
        (
            &["--frame", "a=fixed:1", "--frame", "a=fixed:2"][..],
            "twice",
        ),
    ] {
        let mut args = vec!["--hand", "stream:x", "--seconds", "1"];
        args.extend(flags);
        let (output, json) = record(None, &args);
        one_line_error(&output);
        let error = &json["error"];
        assert_eq!(error["kind"], "usage", "{flags:?}: {json}");
        assert!(error["error"].as_str().unwrap().contains(words), "{json}");
        assert_eq!(
            json["stopped"],
            Value::Null,
            "{flags:?}: refused before recording"
        );
        assert_eq!(json["tracks"], serde_json::json!([]));
    }
}
