//! The `skill` binary end to end: pbdlib agreement through files, clear one-line errors for bad
//! input (exit code 2, never a panic), and the example, select and bench commands.

mod common;

use std::path::{Path, PathBuf};

use common::{ok, one_line_error, s, scratch, skill, synth_2d};
use skillspring_test_support::{floats, max_abs_diff, pbdlib_dir, reproduce_args};

use serde_json::Value;

fn read(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A fresh scratch dir `name` and in it `d.demos.json`: 3 synthetic 2-D reaches without the
/// distractor frame.
fn three_demos(name: &str) -> (PathBuf, PathBuf) {
    let dir = scratch(name);
    let demos = dir.join("d.demos.json");
    synth_2d(&demos, &["--demos", "3", "--no-distractor"]);
    (dir, demos)
}

#[test]
fn train_and_reproduce_files_match_pbdlib() {
    let Some(data) = pbdlib_dir() else {
        return;
    };
    let dir = scratch("pbdlib");
    let model = dir.join("lqr01.model.json");
    let out = skill(&[
        "train",
        s(&data.join("lqr01.demos.json")),
        "--components",
        "3",
        "-o",
        s(&model),
    ]);
    ok(&out);
    let expected = read(&data.join("lqr01.expected.json"));
    let ours = read(&model);
    for key in ["priors", "mu", "sigma"] {
        let diff = max_abs_diff(floats(&ours[key]), floats(&expected[key]));
        assert!(diff < 1e-6, "{key} differs from pbdlib by {diff}");
    }
    for (k, case) in expected["new_repro"].as_array().unwrap().iter().enumerate() {
        let frames = data.join(format!("lqr01.new{}.frames.json", k + 1));
        let x0: Vec<String> = floats(&case["x0"]).iter().map(|v| v.to_string()).collect();
        let repro = dir.join(format!("new{}.repro.json", k + 1));
        let out = skill(&reproduce_args(&model, &frames, &x0.join(","), &[], &repro));
        ok(&out);
        let ours = read(&repro);
        for key in ["attractor", "x"] {
            let diff = max_abs_diff(floats(&ours[key]), floats(&case[key]));
            println!(
                "new situation {}: {key} max |skill - pbdlib| = {diff:.1e}",
                k + 1
            );
            assert!(diff < 1e-6, "new_repro[{k}].{key} differs by {diff}");
        }
    }
}

/// Writes `text` to a file and runs `skill train` on it; returns the one line of stderr.
fn train_error(name: &str, text: &str, components: &str) -> String {
    let dir = scratch("errors");
    let path = dir.join(format!("{name}.demos.json"));
    std::fs::write(&path, text).unwrap();
    let out = skill(&[
        "train",
        s(&path),
        "--components",
        components,
        "-o",
        s(&dir.join("m.json")),
    ]);
    assert_eq!(out.status.code(), Some(2), "{name}: expected exit code 2");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "{name}: {err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{name}: not one line: {err}");
    assert!(
        err.contains(&format!("{name}.demos.json")),
        "{name}: the message does not name the file: {err}"
    );
    err
}

const FRAME: &str = r#"{"A": [[1, 0], [0, 1]], "b": [0, 0]}"#;

#[test]
fn bad_demos_get_one_clear_line_each() {
    let demo = |x: &str, extra: &str| {
        format!(
            r#"{{"dt": 0.01, "frames": ["a"], "demos": [{{"x": {x}{extra}, "frames": [{FRAME}]}}, {{"x": {x}{extra}, "frames": [{FRAME}]}}]}}"#
        )
    };
    let rows = "[[0, 0], [1, 1], [2, 1], [3, 2], [4, 2], [5, 5]]";
    let cases: Vec<(&str, String, &str, &str)> = vec![
        (
            "rows",
            format!(
                r#"{{"dt": 0.01, "frames": ["a"], "demos": [{{"x": {rows}, "frames": [{FRAME}]}}, {{"x": {rows}, "t": [1, 2, 3], "frames": [{FRAME}]}}]}}"#
            ),
            "1",
            "demo 1: x has 6 rows but t has 3",
        ),
        (
            "nan",
            demo("[[0, NaN], [1, 1]]", ""),
            "1",
            "non-finite number",
        ),
        (
            "inf",
            demo("[[0, 1e999], [1, 1]]", ""),
            "1",
            "non-finite number",
        ),
        ("empty", demo("[]", ""), "1", "demo 0: x is empty"),
        (
            "singular",
            format!(
                r#"{{"dt": 0.01, "frames": ["a"], "demos": [{{"x": {rows}, "frames": [{{"A": [[1, 2], [2, 4]], "b": [0, 0]}}]}}]}}"#
            ),
            "1",
            "not invertible",
        ),
        (
            "too_many",
            demo(rows, ""),
            "5",
            "5 components need at least 20 samples",
        ),
        (
            "width",
            demo("[[0, 0], [1]]", ""),
            "1",
            "demo 0: x row 1 has 1 columns but 2 are needed",
        ),
        (
            "unknown",
            demo(rows, r#", "dxx": []"#),
            "1",
            "unknown field `dxx`",
        ),
        (
            "frames",
            format!(
                r#"{{"dt": 0.01, "frames": ["a", "b"], "demos": [{{"x": {rows}, "frames": [{FRAME}]}}]}}"#
            ),
            "1",
            "demo 0: 1 frames given but the file names 2",
        ),
        (
            "zero_k",
            demo(rows, ""),
            "0",
            "components must be between 1 and",
        ),
        (
            "time",
            demo(rows, r#", "t": [1, 2, 2, 3, 4, 5]"#),
            "1",
            "demo 0: t is not increasing at row 2",
        ),
    ];
    for (name, text, k, expected) in cases {
        let err = train_error(name, &text, k);
        assert!(
            err.contains(expected),
            "{name}: expected `{expected}` in: {err}"
        );
    }
}

#[test]
fn bad_reproduce_inputs_are_refused() {
    let (dir, demos) = three_demos("repro-errors");
    let model = dir.join("m.json");
    assert!(
        skill(&["train", s(&demos), "--components", "3", "-o", s(&model)])
            .status
            .success()
    );
    let frames = dir.join("f.json");
    std::fs::write(&frames, format!(r#"{{"frames": [{FRAME}, {FRAME}]}}"#)).unwrap();
    let singular = dir.join("singular.json");
    std::fs::write(
        &singular,
        format!(r#"{{"frames": [{FRAME}, {{"A": [[0, 0], [0, 0]], "b": [0, 0]}}]}}"#),
    )
    .unwrap();
    let one = dir.join("one.json");
    std::fs::write(&one, format!(r#"{{"frames": [{FRAME}]}}"#)).unwrap();
    let broken = dir.join("broken.model.json");
    let mut m = read(&model);
    m["sigma"][0][0][0][0] = serde_json::json!(-1.0);
    std::fs::write(&broken, m.to_string()).unwrap();
    let out = dir.join("r.json");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            reproduce_args(&model, &frames, "1", &[], &out),
            "--x0 has 1 numbers but the model is 2-D",
        ),
        (
            reproduce_args(&model, &singular, "0,0", &[], &out),
            "frame 1 (goal): A is not invertible",
        ),
        (
            reproduce_args(&model, &one, "0,0", &[], &out),
            "the situation gives 1 frames but the model has 2",
        ),
        (
            reproduce_args(&broken, &frames, "0,0", &[], &out),
            "not symmetric positive definite",
        ),
        (
            reproduce_args(&model, &frames, "0,0", &["--dt=-1"], &out),
            "dt must be a positive",
        ),
    ];
    for (args, expected) in cases {
        let o = skill(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(expected), "expected `{expected}` in: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn example_learns_and_reaches_a_new_goal() {
    let dir = scratch("example");
    let out = skill(&["example", "--out", s(&dir), "--dim", "2"]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("mm from the new goal"), "{text}");
    for f in [
        "reach.demos.json",
        "reach.model.json",
        "new.frames.json",
        "new.repro.json",
    ] {
        assert!(dir.join(f).exists(), "{f} not written");
    }
    let frames = read(&dir.join("new.frames.json"));
    let goal = floats(&frames["frames"][1]["b"]);
    let repro = read(&dir.join("new.repro.json"));
    let end = floats(repro["x"].as_array().unwrap().last().unwrap());
    let miss = end
        .iter()
        .zip(&goal)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(miss < 0.03, "ends {miss} m from the new goal");
}

#[test]
fn select_prints_a_bic_table_and_bench_prints_json() {
    let dir = scratch("select");
    let demos = dir.join("d.json");
    synth_2d(&demos, &["--demos", "4", "--samples", "100"]);
    let out = skill(&["select", s(&demos), "--components", "2..4"]);
    ok(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert_eq!(table.lines().count(), 4, "{table}");
    assert_eq!(table.matches("<- lowest").count(), 1, "{table}");
    let out = skill(&[
        "bench",
        s(&demos),
        "--components",
        "3",
        "--repeat",
        "2",
        "--ticks",
        "200",
    ]);
    ok(&out);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "em_median_s",
        "iterations",
        "tick_median_ns",
        "tick_p99_ns",
        "points",
        "components",
        "frames",
        "dim",
    ] {
        assert!(v.get(key).is_some(), "bench output lacks {key}: {v}");
    }
    assert_eq!(v["points"], 400);
    assert_eq!(v["frames"], 3);
    assert_eq!(
        v["moving"],
        serde_json::json!(["start", "goal", "distractor"])
    );
    // Only the named frames change before each tick.
    let bench = |moving: &str| {
        skill(&[
            "bench",
            s(&demos),
            "--components",
            "3",
            "--repeat",
            "1",
            "--ticks",
            "200",
            "--moving",
            moving,
        ])
    };
    let out = bench("goal");
    ok(&out);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["moving"], serde_json::json!(["goal"]));
    let err = one_line_error(&bench("box"));
    assert!(
        err.contains("--moving box: the demos' frames are start, goal, distractor"),
        "{err}"
    );
}

/// A demos file whose attractor samples are drawn from a known mixture of `true_k` Gaussians
/// over `[t; y]` in one identity frame (static samples, dx = ddx = 0, so y is x itself): the
/// components 4 standard deviations apart in time (so that every time bin of the start holds
/// samples) and 8 or more in y, correlated covariances, equal priors. One demo, sorted by time.
fn mixture_demos(true_k: usize, samples: usize, seed: u64) -> Value {
    let mut rng = skillspring_model::rng::Rng::seed(seed);
    let mut points: Vec<(f64, [f64; 2])> = (0..samples)
        .map(|n| {
            let i = n % true_k;
            let t = (i as f64 + 0.5) / true_k as f64 + 0.25 / true_k as f64 * rng.normal();
            let (z1, z2) = (rng.normal(), rng.normal());
            let y = [
                (i as f64 * 1.3).sin() + 0.05 * z1,
                (i as f64 * 0.7).cos() + 0.03 * z1 + 0.04 * z2,
            ];
            (t, y)
        })
        .collect();
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(points.windows(2).all(|w| w[1].0 > w[0].0));
    let zeros = vec![[0.0, 0.0]; samples];
    serde_json::json!({
        "dt": 0.01,
        "frames": ["world"],
        "demos": [{
            "t": points.iter().map(|p| p.0).collect::<Vec<_>>(),
            "x": points.iter().map(|p| p.1).collect::<Vec<_>>(),
            "dx": zeros, "ddx": zeros,
            "frames": [{"A": [[1.0, 0.0], [0.0, 1.0]], "b": [0.0, 0.0]}]
        }]
    })
}

#[test]
fn select_picks_the_number_of_components_the_data_was_drawn_from() {
    let dir = scratch("select-known-k");
    for (true_k, seed) in [(2, 1), (3, 2), (4, 3)] {
        let demos = dir.join(format!("k{true_k}.json"));
        let n = 200 * true_k;
        std::fs::write(&demos, mixture_demos(true_k, n, seed).to_string()).unwrap();
        let out = skill(&["select", s(&demos), "--components", "1..6", "--json"]);
        ok(&out);
        let rows: Vec<Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 6);
        // (K, mean LL, parameters, BIC) of the Ks that trained.
        let mut scored = Vec::new();
        for row in &rows {
            let k = row["components"].as_u64().unwrap() as usize;
            if let Some(e) = row.get("error") {
                // A start with too few samples in a time bin, say; not BIC's business, but the
                // true K and its neighbours must train.
                assert!(k > true_k + 1, "K = {k} failed: {e}");
                println!("true K = {true_k}: K = {k}: {e}");
                continue;
            }
            let fit = (
                k,
                row["log_likelihood"].as_f64().unwrap(),
                row["parameters"].as_u64().unwrap() as usize,
                row["bic"].as_f64().unwrap(),
            );
            println!(
                "true K = {true_k}: K = {k}, mean LL {:.4}, BIC {:.1}",
                fit.1, fit.3
            );
            scored.push(fit);
        }
        let best = scored.iter().min_by(|a, b| a.3.total_cmp(&b.3)).unwrap().0;
        assert_eq!(
            best, true_k,
            "BIC picked K = {best} for data of {true_k} components"
        );
        for (k, ll, params, bic) in scored {
            // One frame, V = 3: per component a mean (3) and a covariance (6), plus K - 1 priors.
            assert_eq!(params, (k - 1) + k * 9, "K = {k}: parameters");
            let expected = -2.0 * n as f64 * ll + params as f64 * (n as f64).ln();
            assert!(
                (bic - expected).abs() < 1e-6 * expected.abs(),
                "K = {k}: BIC {bic}, -2 N LL + n_params ln N = {expected}"
            );
        }
        let out = skill(&["select", s(&demos), "--components", "1..6"]);
        let table = String::from_utf8_lossy(&out.stdout);
        let marked: Vec<&str> = table.lines().filter(|l| l.contains("<- lowest")).collect();
        assert_eq!(marked.len(), 1, "{table}");
        assert!(
            marked[0].trim_start().starts_with(&format!("{true_k} ")),
            "the table marks another K: {table}"
        );
    }
}

#[test]
fn help_explains_every_command() {
    let out = skill(&["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["train", "reproduce", "bench", "select", "synth", "example"] {
        assert!(text.contains(cmd), "--help does not mention {cmd}: {text}");
    }
    let out = skill(&["reproduce", "--help"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("--stiffness"));
}

#[test]
fn bad_training_settings_are_refused_with_the_trainers_message() {
    let dir = scratch("settings");
    let demos = dir.join("d.demos.json");
    synth_2d(&demos, &["--demos", "3"]);
    let out = skill(&[
        "train",
        s(&demos),
        "--components",
        "2",
        "--min-iter",
        "0",
        "-o",
        s(&dir.join("m.json")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    // The trainer replies the same text (tests/trainer.rs), and so the Python client raises it.
    assert!(
        err.contains(
            "settings: min_iter must be at least 1 (EM compares each iteration with the one before), got 0"
        ),
        "{err}"
    );
}

#[test]
fn training_for_variable_stiffness_is_kept_in_the_model_and_a_mismatch_is_warned_of() {
    let (dir, demos) = three_demos("variable-stiffness");
    let (variable, constant) = (dir.join("variable.json"), dir.join("constant.json"));
    let train = |extra: &[&str], out: &Path| {
        let mut args = vec!["train", s(&demos), "--components", "3", "-o", s(out)];
        args.extend(extra);
        skill(&args)
    };
    ok(&train(
        &["--stiffness", "variable", "--kp-max", "180"],
        &variable,
    ));
    ok(&train(&[], &constant));
    assert_eq!(
        read(&variable)["settings"]["variable_stiffness"],
        serde_json::json!({"kp_min": 50.0, "kp_max": 180.0})
    );
    assert_eq!(
        read(&constant)["settings"]["variable_stiffness"],
        Value::Null
    );
    let err = one_line_error(&train(&["--kp-min", "10"], &dir.join("x.json")));
    assert!(
        err.contains("--kp-min/--kp-max need --stiffness variable"),
        "{err}"
    );
    let err = one_line_error(&train(
        &["--stiffness", "variable", "--kp-min", "300"],
        &dir.join("x.json"),
    ));
    assert!(
        err.contains("variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = 300, kp_max = 200"),
        "{err}"
    );

    let frames = dir.join("f.json");
    std::fs::write(&frames, format!(r#"{{"frames": [{FRAME}, {FRAME}]}}"#)).unwrap();
    let out = dir.join("r.json");
    let reproduce = |model: &Path, extra: &[&str]| {
        let o = skill(&reproduce_args(model, &frames, "0,0", extra, &out));
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let matching = [
        "--stiffness",
        "variable",
        "--kp-min",
        "50",
        "--kp-max",
        "180",
    ];
    // From 0,0 in these frames the plan's first attractor is far from x0, which is warned of
    // too: only the stiffness warning is looked at here.
    assert!(!reproduce(&variable, &matching).contains("learned for"));
    assert!(!reproduce(&constant, &[]).contains("learned for"));
    let err = reproduce(&variable, &[]);
    assert!(
        err.contains(
            "warning: the model's attractor was learned for variable stiffness in [50, 180]"
        ),
        "{err}"
    );
    let err = reproduce(&variable, &["--stiffness", "variable"]);
    assert!(
        err.contains("learned for variable stiffness in [50, 180]"),
        "{err}"
    );
    let err = reproduce(&constant, &["--stiffness", "variable"]);
    assert!(
        err.contains("warning: the model's attractor was learned for constant gains (kp = 100)"),
        "{err}"
    );
}
