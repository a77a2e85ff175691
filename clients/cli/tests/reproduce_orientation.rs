//! `skill reproduce` of a skill with orientation (docs/method.md, item 12): the file carries
//! `q_attractor`, `q_cov`, `q` and `omega`; `--q0` is the hand's start orientation, from which
//! the orientation spring integrates; a `--q0` that is not a unit quaternion, or given for a
//! model without orientation, is refused with one line.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;
use skillspring_proto::quat;

use common::{ok, one_line_error, s, scratch, skill, stdout};

fn read(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn quaternion(v: &Value) -> [f64; 4] {
    <[f64; 4]>::try_from(floats(v).as_slice()).expect("4 numbers")
}

/// A model trained (`--init kbins`) on generated 3-D reach demos, with orientation or without,
/// and the situation and start of the first demo: (model, frames file, x0).
fn trained(dir: &Path, orientation: bool) -> (PathBuf, PathBuf, String) {
    let name = if orientation { "q" } else { "plain" };
    let demos = dir.join(format!("{name}.demos.json"));
    let mut synth = vec!["synth", "--task", "reach", "--dim", "3", "--samples", "100"];
    if orientation {
        synth.push("--orientation");
    }
    synth.extend(["-o", s(&demos)]);
    ok(&skill(&synth));
    let model = dir.join(format!("{name}.model.json"));
    ok(&skill(&[
        "train",
        s(&demos),
        "--components",
        "3",
        "--init",
        "kbins",
        "-o",
        s(&model),
    ]));
    let first = &read(&demos)["demos"][0];
    let frames = dir.join(format!("{name}.frames.json"));
    let situation = serde_json::json!({ "frames": first["frames"] });
    std::fs::write(&frames, situation.to_string()).unwrap();
    let x0 = floats(&first["x"][0])
        .iter()
        .map(f64::to_string)
        .collect::<Vec<_>>()
        .join(",");
    (model, frames, x0)
}

/// `skill reproduce MODEL --frames FRAMES --x0 X0 -o OUT EXTRA...`.
fn run_reproduce(model: &Path, frames: &Path, x0: &str, extra: &[&str], out: &Path) -> Output {
    let mut args = vec![
        "reproduce",
        s(model),
        "--frames",
        s(frames),
        "--x0",
        x0,
        "-o",
        s(out),
    ];
    args.extend(extra);
    skill(&args)
}

/// 150 steps of 10 ms, read back.
fn reproduce(model: &Path, frames: &Path, x0: &str, extra: &[&str], out: &Path) -> Value {
    let mut args = vec!["--dt", "0.01", "--steps", "150"];
    args.extend(extra);
    ok(&run_reproduce(model, frames, x0, &args, out));
    read(out)
}

/// Every orientation field has a row per step, of its size; q and q_attractor are unit.
fn check_orientation_fields(r: &Value) {
    for (field, width) in [("q_attractor", 4), ("q", 4), ("omega", 3)] {
        let rows = r[field].as_array().unwrap_or_else(|| panic!("no {field}"));
        assert_eq!(rows.len(), 150, "{field}");
        for row in rows {
            let row = floats(row);
            assert_eq!(row.len(), width, "{field}");
            if width == 4 {
                let norm = quat::quaternion_norm(<[f64; 4]>::try_from(row.as_slice()).unwrap());
                assert!((norm - 1.0).abs() < 1e-12, "{field}: norm {norm}");
            }
        }
    }
    let cov = r["q_cov"].as_array().expect("q_cov");
    assert_eq!(cov.len(), 150);
    assert!(cov.iter().all(|m| m.as_array().unwrap().len() == 3));
}

/// Whether `a` and `b` are the same rotation within `tol` (q ≡ −q).
fn same_rotation(a: [f64; 4], b: [f64; 4], tol: f64) -> bool {
    let d = |sign: f64| {
        (0..4)
            .map(|k| (a[k] - sign * b[k]).abs())
            .fold(0.0, f64::max)
    };
    d(1.0).min(d(-1.0)) < tol
}

#[test]
fn reproduce_writes_the_orientation_from_q0() {
    let dir = scratch("reproduce-orientation");
    let (model, frames, x0) = trained(&dir, true);
    let plain = reproduce(&model, &frames, &x0, &[], &dir.join("identity.repro.json"));
    check_orientation_fields(&plain);
    // 60° about (1, 1, 1)/√3: x, y, z = sin 30° / √3, w = cos 30°.
    let (a, w) = (0.5 / 3f64.sqrt(), 0.75f64.sqrt());
    let q0 = [a, a, a, w];
    let arg = q0.map(|v| v.to_string()).join(",");
    let turned = reproduce(
        &model,
        &frames,
        &x0,
        &["--q0", &arg],
        &dir.join("q0.repro.json"),
    );
    check_orientation_fields(&turned);
    // Row 1 is the state one step from q0 at rest: q_1 = Exp(ω_1 dt / 2) ⊗ q0.
    for (r, start) in [(&plain, quat::IDENTITY), (&turned, q0)] {
        let omega = floats(&r["omega"][0]);
        let expected = quat::mul(quat::exp([0, 1, 2].map(|k| omega[k] * 0.01 / 2.0)), start);
        let q1 = quaternion(&r["q"][0]);
        assert!(
            same_rotation(q1, expected, 1e-12),
            "{q1:?} is not one step from {start:?}"
        );
    }
    assert!(!same_rotation(
        quaternion(&plain["q"][0]),
        quaternion(&turned["q"][0]),
        1e-3
    ));
    // The positions do not depend on the hand's orientation.
    assert_eq!(plain["x"], turned["x"]);
    // q0 is normalised within 1 %.
    let near = reproduce(
        &model,
        &frames,
        &x0,
        &["--q0", "0,0,0,1.005"],
        &dir.join("near.repro.json"),
    );
    assert_eq!(near["q"], plain["q"]);
}

#[test]
fn a_bad_q0_is_refused_with_one_line() {
    let dir = scratch("reproduce-q0-errors");
    let (model, frames, x0) = trained(&dir, true);
    let (plain_model, plain_frames, plain_x0) = trained(&dir, false);
    let out = dir.join("r.json");
    let args = |model: &Path, frames: &Path, x0: &str, q0: &str| {
        run_reproduce(model, frames, x0, &[&format!("--q0={q0}")], &out)
    };
    for (q0, expected) in [
        ("0,0,1", "--q0 has 3 numbers: a quaternion is x,y,z,w"),
        ("0,0,0,2", "norm 2.0000: not a unit quaternion within 1 %"),
        ("0,0,0,0", "norm 0.0000: not a unit quaternion within 1 %"),
        ("0,0,0,NaN", "not a unit quaternion within 1 %"),
    ] {
        let err = one_line_error(&args(&model, &frames, &x0, q0));
        assert!(err.contains(expected), "--q0 {q0}: {err}");
    }
    let err = one_line_error(&args(&plain_model, &plain_frames, &plain_x0, "0,0,0,1"));
    assert!(err.contains("has no orientation"), "{err}");
    assert!(!out.exists(), "nothing written on a refusal");
    let help = skill(&["reproduce", "--help"]);
    ok(&help);
    assert!(stdout(&help).contains("--q0"), "{}", stdout(&help));
}
