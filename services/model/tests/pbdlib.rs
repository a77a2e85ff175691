//! Conformance with pbdlib-matlab on its own data (`../shared/data/pbdlib`, GPLv3, read in
//! place, never copied). Skipped, with a message, when that folder is absent.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use serde_json::Value;
use skillspring_model::offline::{reproduce, situation_from_file, ReproduceSettings, Situation};
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::{DemosFile, FramesFile, TrainingSettings};
use skillspring_test_support::{floats, max_abs_diff, pbdlib_dir};

fn read<T: serde::de::DeserializeOwned>(path: PathBuf) -> T {
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

/// How close to pbdlib's numbers ours must be: they differ by 3e-14 at most here (rounding in
/// a different order of the same sums); 1e-12 leaves room for another CPU's libm, not for a
/// different computation.
const TOL: f64 = 1e-12;

/// Trains on `demos` with pbdlib's recipe (K = 3) and checks the model and every reproduction
/// against pbdlib's own results: priors, means and covariances to `TOL`, the EM's iterations and
/// log-likelihood, and the attractor, its covariance and the motion in the four new situations
/// and in each demonstration's own frames.
fn assert_matches_pbdlib(dir: &Path, demos: &DemosFile, label: &str) {
    let expected: Value = read(dir.join("lqr01.expected.json"));
    let settings = TrainingSettings::with_components(3);
    let model = train(demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    let file = serde_json::to_value(model.to_file()).unwrap();
    for key in ["priors", "mu", "sigma"] {
        let diff = max_abs_diff(floats(&file[key]), floats(&expected[key]));
        println!("{label}: {key}: max |ours - pbdlib| = {diff:.2e}");
        assert!(diff < TOL, "{label}: {key} differs by {diff}");
    }
    assert_eq!(
        model.info.iterations as u64,
        expected["iterations"].as_u64().unwrap(),
        "{label}: EM iterations"
    );
    let ll_diff = (model.info.log_likelihood - expected["log_likelihood"].as_f64().unwrap()).abs();
    assert!(
        ll_diff < 1e-9,
        "{label}: log-likelihood differs by {ll_diff}"
    );

    let mut repro_settings = ReproduceSettings::for_model(&model);
    repro_settings.steps = expected["config"]["steps"].as_u64().unwrap() as usize;
    repro_settings.dt = expected["config"]["dt"].as_f64().unwrap();
    for (k, case) in expected["new_repro"].as_array().unwrap().iter().enumerate() {
        let frames: FramesFile = read(dir.join(format!("lqr01.new{}.frames.json", k + 1)));
        let situation = situation_from_file(&frames, &model, repro_settings.steps).unwrap();
        let place = (
            format!("new situation {}", k + 1),
            format!("new_repro[{k}]"),
        );
        assert_reproduces_like(&model, &situation, &repro_settings, case, label, place);
    }
    for (k, case) in expected["train_repro"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let frames = FramesFile {
            frames: demos.demos[k].frames.clone(),
            input: None,
        };
        let situation = situation_from_file(&frames, &model, repro_settings.steps).unwrap();
        let place = (format!("demo {}", k + 1), format!("train_repro[{k}]"));
        assert_reproduces_like(&model, &situation, &repro_settings, case, label, place);
    }
}

/// Reproduces `model` in `situation` from pbdlib's `case["x0"]` and checks the attractor, its
/// covariance and the motion against `case` to `TOL`; `place` names the case (as printed, as
/// in pbdlib's file).
fn assert_reproduces_like(
    model: &TrainedModel,
    situation: &Situation,
    settings: &ReproduceSettings,
    case: &Value,
    label: &str,
    (shown, field): (String, String),
) {
    let repro = reproduce(model, situation, &floats(&case["x0"]), settings).unwrap();
    let repro = serde_json::to_value(repro).unwrap();
    for key in ["attractor", "attractor_cov", "x"] {
        let diff = max_abs_diff(floats(&repro[key]), floats(&case[key]));
        println!("{label}: {shown}: {key}: max |ours - pbdlib| = {diff:.2e}");
        assert!(diff < TOL, "{label}: {field}.{key} differs by {diff}");
    }
}

#[test]
fn lqr01_training_and_reproduction_match_pbdlib() {
    let Some(dir) = pbdlib_dir() else { return };
    let demos: DemosFile = read(dir.join("lqr01.demos.json"));
    assert_matches_pbdlib(&dir, &demos, "given dx, ddx");
}

/// The same file without `dx` and `ddx`: the forward differences `skill train` derives from `x`
/// (last sample 0) are pbdlib's, so the model and every reproduction still match pbdlib's.
#[test]
fn derivatives_estimated_from_x_are_pbdlibs() {
    let Some(dir) = pbdlib_dir() else { return };
    let mut bare: DemosFile = read(dir.join("lqr01.demos.json"));
    for d in &mut bare.demos {
        d.dx = None;
        d.ddx = None;
    }
    assert_matches_pbdlib(&dir, &bare, "dx, ddx from x");
}
