//! Variable stiffness that reproduces the demos (docs/method.md, item 7). A model learned for the
//! constant gains kp, kv and driven with variable ones (K^P from the GMR covariance in
//! `[kp_min, kp_max]`, K^V = 2 (K^P)^(1/2)) drifts from the demos: its attractor was solved for
//! other gains. Trained with `variable_stiffness` the attractor is solved for the gains the
//! model itself gives (a fixed point, `train::fit_prepared`); in each demo's own situation, from
//! its first position, the variable reproduction then stays as close to the demo as the
//! constant reproduction of the constant model.
//!
//! Synthetic reach (2-D, start, goal and a distractor frame, 6 demos of 2 s at 100 Hz, K = 6),
//! clean with exact derivatives, and with 2 mm of position noise smoothed over 0.2 s; and each
//! demo alone, where the model holds the path and only the gains' consistency is left.
//! `cargo test --release --workspace --test variable_stiffness -- --nocapture` prints the
//! figures.

mod common;

use std::ops::ControlFlow;

use skillspring_model::demos::{check_demos, CheckedDemos};
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::stiffness::Stiffness;
use skillspring_model::synthetic::reach_demos;
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::{DemosFile, InputKind, KpRange, TrainingSettings};

const COMPONENTS: usize = 6;
/// Position noise (m), per coordinate, and the smoothing window (s) of the noisy case (the
/// window `tests/smoothing.rs` chose).
const NOISE: f64 = 0.002;
const SMOOTH: f64 = 0.2;

/// The reach demos: clean with their exact derivatives; with noise, positions only (dx, ddx
/// derived) with `noise` m on x.
fn demos(noise: f64) -> DemosFile {
    if noise > 0.0 {
        common::reach_positions_2d(noise)
    } else {
        reach_demos(&common::reach_task_2d())
    }
}

fn range() -> KpRange {
    let kp = TrainingSettings::with_components(COMPONENTS).kp;
    // The default range of `skill reproduce --stiffness variable`.
    KpRange {
        kp_min: kp / 2.0,
        kp_max: 2.0 * kp,
    }
}

fn trained(file: &DemosFile, smooth: Option<f64>, variable: Option<KpRange>) -> TrainedModel {
    let settings = TrainingSettings {
        smooth,
        variable_stiffness: variable,
        ..TrainingSettings::with_components(COMPONENTS)
    };
    train(file, &settings, |_| ControlFlow::Continue(())).unwrap()
}

/// Reproduction of each demo in its own (fixed) frames from its first position: the largest
/// distance to the demo's path (m) per demo, and the largest ratio of K^P's eigenvalues met
/// (1 for constant gains).
fn distances(model: &TrainedModel, stiffness: Stiffness, paths: &CheckedDemos) -> (Vec<f64>, f64) {
    let mut spread: f64 = 1.0;
    let per_demo = paths
        .demos
        .iter()
        .map(|demo| {
            let n = demo.x.len();
            let frames = demo.frames.iter().map(|poses| {
                assert!(
                    poses.iter().all(|p| p == &poses[0]),
                    "the reach frames are fixed"
                );
                poses[0].clone()
            });
            let settings = ReproduceSettings {
                steps: n - 1,
                stiffness,
                ..ReproduceSettings::for_model(model)
            };
            let x0: Vec<f64> = demo.x[0].iter().copied().collect();
            let r = reproduce(model, &Situation::fixed(frames), &x0, &settings).unwrap();
            for k in r.stiffness.iter().flatten() {
                // 2-D: the eigenvalues of [[a, b], [b, c]].
                let (a, b, c) = (k[0][0], k[0][1], k[1][1]);
                let (mean, half) = ((a + c) / 2.0, (((a - c) / 2.0).powi(2) + b * b).sqrt());
                spread = spread.max((mean + half) / (mean - half));
            }
            // Row m of the reproduction is the state at t_{m+1}: demo sample m + 1.
            r.x.iter()
                .enumerate()
                .map(|(m, x)| {
                    let want = &demo.x[m + 1];
                    ((x[0] - want[0]).powi(2) + (x[1] - want[1]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max)
        })
        .collect();
    (per_demo, spread)
}

/// The three reproductions' largest distances to each demo's path, in mm.
fn report(name: &str, baseline: &[f64], mismatched: &[f64], consistent: &[f64]) {
    let r = range();
    println!(
        "{name}: largest distance to each demo's path (mm), K^P in [{}, {}]",
        r.kp_min, r.kp_max
    );
    println!(
        "  constant model, constant gains:          {}",
        mm(baseline)
    );
    println!(
        "  constant model, variable gains (before): {}",
        mm(mismatched)
    );
    println!(
        "  variable model, variable gains:          {}",
        mm(consistent)
    );
}

fn mm(v: &[f64]) -> String {
    v.iter()
        .map(|d| format!("{:.1}", d * 1e3))
        .collect::<Vec<_>>()
        .join(" ")
}

/// One case: the paths to compare with are the clean demos' (the truth, for noisy demos too).
fn check(name: &str, file: &DemosFile, smooth: Option<f64>) {
    let truth = check_demos(&demos(0.0), InputKind::Time).unwrap();
    let r = range();
    let variable = Stiffness::Variable {
        kp_min: r.kp_min,
        kp_max: r.kp_max,
    };
    let constant_model = trained(file, smooth, None);
    let constant = Stiffness::Constant {
        kp: constant_model.info.kp,
        kv: constant_model.info.kv,
    };
    let variable_model = trained(file, smooth, Some(r));

    let (baseline, _) = distances(&constant_model, constant, &truth);
    let (mismatched, _) = distances(&constant_model, variable, &truth);
    let (consistent, spread) = distances(&variable_model, variable, &truth);
    report(name, &baseline, &mismatched, &consistent);
    println!("  K^P eigenvalue ratio up to {spread:.2}");

    // The gains really vary, and driven with them the constant model drifts: the case tests
    // something.
    assert!(spread > 2.0, "K^P barely varies: eigenvalue ratio {spread}");
    assert!(
        mean(&mismatched) > 1.3 * mean(&baseline),
        "{name}: no drift to correct"
    );
    // Six demos of different situations: GMR's compromise between them dominates the
    // distance, and the gains shape how it shows in each demo. As close as the constant
    // reproduction: no farther on average or at worst, and per demo within a quarter.
    assert!(mean(&consistent) <= mean(&baseline), "{name}: mean");
    assert!(worst(&consistent) <= worst(&baseline), "{name}: worst");
    for (i, (c, b)) in consistent.iter().zip(&baseline).enumerate() {
        assert!(
            *c <= b * 1.25,
            "{name}, demo {i}: variable {:.1} mm vs constant {:.1} mm",
            c * 1e3,
            b * 1e3
        );
    }
}

fn worst(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn learned_for_variable_stiffness_the_reproduction_follows_each_demo_as_the_constant_one() {
    check("clean demos", &demos(0.0), None);
}

/// Each demo alone: a model of one demo holds its path (K = 6 over 2 s), so what is left is
/// the consistency of the gains; the distance to the path, per demo.
#[test]
fn one_demo_alone_is_reproduced_with_variable_stiffness_as_with_constant() {
    let file = demos(0.0);
    let r = range();
    let variable = Stiffness::Variable {
        kp_min: r.kp_min,
        kp_max: r.kp_max,
    };
    let (mut baseline, mut mismatched, mut consistent) = (vec![], vec![], vec![]);
    for i in 0..file.demos.len() {
        let one = DemosFile {
            demos: vec![file.demos[i].clone()],
            ..file.clone()
        };
        let truth = check_demos(&one, InputKind::Time).unwrap();
        let constant_model = trained(&one, None, None);
        let constant = Stiffness::Constant {
            kp: constant_model.info.kp,
            kv: constant_model.info.kv,
        };
        let variable_model = trained(&one, None, Some(r));
        baseline.push(distances(&constant_model, constant, &truth).0[0]);
        mismatched.push(distances(&constant_model, variable, &truth).0[0]);
        consistent.push(distances(&variable_model, variable, &truth).0[0]);
    }
    report("each demo alone", &baseline, &mismatched, &consistent);
    // The model holds the path with either gains, to a few millimetres of time stepping (the
    // same pbdlib recipe; larger gains make more of it), and the mismatch was decimetres.
    for (i, ((c, b), m)) in consistent
        .iter()
        .zip(&baseline)
        .zip(&mismatched)
        .enumerate()
    {
        assert!(
            *c <= b + 0.005 && *m > 10.0 * b,
            "demo {i}: variable {:.1} mm, constant {:.1} mm, before {:.1} mm",
            c * 1e3,
            b * 1e3,
            m * 1e3
        );
    }
}

#[test]
fn the_same_with_noisy_demos_smoothed() {
    check(
        &format!("demos with {} mm noise, --smooth {SMOOTH}", NOISE * 1e3),
        &demos(NOISE),
        Some(SMOOTH),
    );
}
