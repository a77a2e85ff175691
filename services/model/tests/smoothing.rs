//! The case, on the synthetic reach (2-D, start, goal and a distractor frame, 6 demos
//! of 2 s at 100 Hz): positions with 2 mm of Gaussian noise (seeded) and no dx/ddx in the
//! demos. With forward differences (the default) the attractor samples are mostly noise and
//! the warning fires; smoothed over 0.2 s the model finds the goal frame and reproduces the
//! path of a model trained on the same demos without noise; clean demos raise no warning.
//!
//! Reference path: the reproduction, in the same new situation from the same start, of the
//! model trained on the noise-free demos (also without dx/ddx, so forward differences, which
//! are exact enough on noise-free 100 Hz data: the existing reach tests' model).
//! `cargo test --release -p skillspring-model --test smoothing -- --nocapture` prints the figures.

mod common;

use std::ops::ControlFlow;

use nalgebra::DVector;
use skillspring_model::demos::{check_demos_smoothed, NOISE_RATIO_LIMIT};
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::random_situation;
use skillspring_model::train::{noise_warning, train};
use skillspring_model::TrainedModel;
use skillspring_proto::{DemosFile, InputKind, ReproFile, TrainingSettings};

const GOAL: usize = 1;
const DISTRACTOR: usize = 2;
/// Position noise (m), per coordinate.
const NOISE: f64 = 0.002;
/// The smoothing window of the test (s): 21 samples at 100 Hz. Measured max path errors over
/// the 4 situations: 0.05 s 40-129 mm, 0.1 s 14-46 mm, 0.15 s 8-41 mm, 0.2 s 8-15 mm,
/// 0.3 s 8-13 mm.
const SMOOTH: f64 = 0.2;
const COMPONENTS: usize = 6;

/// The reach demos without dx/ddx (derived from x), with `noise` m of Gaussian noise on x.
fn demos(noise: f64) -> DemosFile {
    common::reach_positions_2d(noise)
}

fn settings(smooth: Option<f64>) -> TrainingSettings {
    TrainingSettings {
        smooth,
        ..TrainingSettings::with_components(COMPONENTS)
    }
}

fn trained(file: &DemosFile, smooth: Option<f64>) -> TrainedModel {
    train(file, &settings(smooth), |_| ControlFlow::Continue(())).unwrap()
}

fn path(repro: &ReproFile) -> Vec<DVector<f64>> {
    repro
        .x
        .iter()
        .map(|r| DVector::from_column_slice(r))
        .collect()
}

/// What a model does in one new situation, against the reference path.
struct Outcome {
    /// max_n |x_n - x_ref_n| (m).
    max_error: f64,
    /// Mean relevance of the goal frame over the last 20% of the motion.
    late_goal: f64,
    /// Mean relevance of the distractor over the motion.
    distractor: f64,
}

fn outcomes(model: &TrainedModel, reference: &TrainedModel) -> Vec<Outcome> {
    let settings = ReproduceSettings::for_model(reference);
    // A seed the demos were not drawn with: goal poses EM never saw.
    let mut rng = Rng::seed(2024);
    (0..4)
        .map(|_| {
            let situation = random_situation(2, true, &mut rng);
            let x0: Vec<f64> = situation.start.b.iter().copied().collect();
            let run = |m: &TrainedModel| {
                reproduce(m, &Situation::fixed(situation.frames()), &x0, &settings).unwrap()
            };
            let (repro, expected) = (run(model), run(reference));
            let max_error = path(&repro)
                .iter()
                .zip(path(&expected))
                .map(|(x, r)| (x - r).norm())
                .fold(0.0, f64::max);
            let n = repro.relevance.len();
            let late = &repro.relevance[n - n / 5..];
            Outcome {
                max_error,
                late_goal: late.iter().map(|r| r[GOAL]).sum::<f64>() / late.len() as f64,
                distractor: repro.relevance.iter().map(|r| r[DISTRACTOR]).sum::<f64>() / n as f64,
            }
        })
        .collect()
}

fn report(name: &str, outcomes: &[Outcome]) {
    for (k, o) in outcomes.iter().enumerate() {
        println!(
            "{name}, situation {k}: max path error {:.1} mm, goal relevance (last 20%) {:.3}, \
             distractor relevance (mean) {:.3}",
            o.max_error * 1e3,
            o.late_goal,
            o.distractor
        );
    }
}

#[test]
fn smoothing_noisy_demos_recovers_the_frame_and_the_path_and_the_warning_says_when() {
    let (clean, noisy) = (demos(0.0), demos(NOISE));
    let reference = trained(&clean, None);

    // The measure of the warning, as the threshold's justification quotes it.
    let kv = settings(None).kv_or_default();
    let ratio = |file: &DemosFile, smooth: Option<f64>| {
        check_demos_smoothed(file, InputKind::Time, smooth)
            .unwrap()
            .derivative_noise(100.0, kv)
            .unwrap()
            .ratio
    };
    println!(
        "attractor/position sample-to-sample RMS ratio (limit {NOISE_RATIO_LIMIT}): clean {:.2}, \
         clean smoothed {:.2}, 2 mm noise {:.1}, 2 mm noise smoothed over {SMOOTH} s {:.2}",
        ratio(&clean, None),
        ratio(&clean, Some(SMOOTH)),
        ratio(&noisy, None),
        ratio(&noisy, Some(SMOOTH)),
    );

    // (b) Without smoothing the warning fires and names --smooth with a window to try.
    let warning = noise_warning(&noisy, &settings(None))
        .unwrap()
        .expect("a warning on noisy demos with forward differences");
    println!("{warning}");
    assert!(warning.to_string().contains("--smooth"), "{warning}");
    let (suggested, _) = warning.suggestion.expect("a window to try");
    assert!(suggested <= 0.2, "suggests {suggested} s");
    // (c) None on clean demos, and none once smoothed.
    assert_eq!(noise_warning(&clean, &settings(None)).unwrap(), None);
    assert_eq!(
        noise_warning(&noisy, &settings(Some(SMOOTH))).unwrap(),
        None
    );

    // (a) Smoothed: the goal frame leads the end of the motion, and the path is the clean one.
    let smoothed = outcomes(&trained(&noisy, Some(SMOOTH)), &reference);
    let unsmoothed = outcomes(&trained(&noisy, None), &reference);
    report(&format!("2 mm noise, smoothed over {SMOOTH} s"), &smoothed);
    report("2 mm noise, forward differences", &unsmoothed);
    for (k, o) in smoothed.iter().enumerate() {
        assert!(
            o.late_goal >= 0.9,
            "situation {k}: goal relevance {:.3}",
            o.late_goal
        );
        assert!(
            o.distractor < 0.05,
            "situation {k}: distractor {:.3}",
            o.distractor
        );
        assert!(
            o.max_error < 0.02,
            "situation {k}: {:.1} mm off",
            o.max_error * 1e3
        );
    }
    // Without smoothing the same demos give a path far off (what the issue reports).
    let worst = unsmoothed.iter().map(|o| o.max_error).fold(0.0, f64::max);
    assert!(
        worst > 0.04,
        "unsmoothed worst error only {:.1} mm",
        worst * 1e3
    );
}
