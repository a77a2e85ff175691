//! Driving inputs other than time, variable stiffness and stochastic reproduction, on
//! synthetic data generated here.

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use skillspring_model::frame::Frame;
use skillspring_model::reproduce::{reproduce, ReproduceSettings, Situation};
use skillspring_model::rng::Rng;
use skillspring_model::stiffness::Stiffness;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachTask};
use skillspring_model::train::train;
use skillspring_proto::{
    Demo, DemosFile, FrameMatrix, FrameOffset, FrameSpec, InitKind, InputKind, TrainingSettings,
};

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn situation_of(frames: Vec<Frame>) -> Situation {
    Situation {
        frames: frames.into_iter().map(|f| vec![f]).collect(),
        input: None,
    }
}

#[test]
fn phase_driven_skill_reaches_new_goals() {
    let task = ReachTask {
        dim: 2,
        demos: 6,
        distractor: false,
        seed: 5,
        ..ReachTask::default()
    };
    let demos = reach_demos(&task);
    let settings = TrainingSettings {
        input: InputKind::Phase,
        ..TrainingSettings::with_components(5)
    };
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(model.input.kind, InputKind::Phase);
    assert!(
        (model.input.phase_tau - 2.0).abs() < 1e-12,
        "tau is the mean demo duration"
    );
    let mut rs = ReproduceSettings::for_model(&model);
    rs.steps = 300;
    let mut rng = Rng::seed(99);
    for _ in 0..4 {
        let s = random_situation(2, false, &mut rng);
        let repro =
            reproduce(&model, &situation_of(s.frames()), s.start.b.as_slice(), &rs).unwrap();
        // The phase decays from 1 towards 0 along the motion.
        assert!(
            repro.input[0][0] < 1.0 && repro.input[0][0] > 0.97,
            "s(dt) = {}",
            repro.input[0][0]
        );
        assert!(repro.input.windows(2).take(199).all(|w| w[1][0] < w[0][0]));
        assert!(
            repro.input.windows(2).all(|w| w[1][0] <= w[0][0]),
            "held at the end of the demonstrated range"
        );
        let miss = distance(repro.x.last().unwrap(), s.goal.b.as_slice());
        println!("phase input: ends {:.1} mm from the goal", miss * 1e3);
        assert!(miss < 0.02, "ends {miss} m from the goal");
    }
}

/// A time-invariant skill driven by a task variable o (say an object's height): the hand holds
/// the pose `[o, 0.5 o^2]`. Static samples (dx = ddx = 0), so the attractor is the pose itself.
#[test]
fn task_variable_skill_follows_its_input() {
    let pose = |o: f64| vec![o, 0.5 * o * o];
    let identity = FrameSpec {
        a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
        b: FrameOffset::Constant(vec![0.0, 0.0]),
    };
    let mut rng = Rng::seed(3);
    let demos = (0..3)
        .map(|_| {
            let o: Vec<f64> = (0..150)
                .map(|n| -1.0 + 2.0 * n as f64 / 149.0 + 0.01 * rng.normal())
                .collect();
            Demo {
                t: None,
                x: o.iter().map(|&o| pose(o)).collect(),
                dx: Some(vec![vec![0.0, 0.0]; o.len()]),
                ddx: Some(vec![vec![0.0, 0.0]; o.len()]),
                input: Some(o.iter().map(|&o| vec![o]).collect()),
                frames: vec![identity.clone()],
            }
        })
        .collect();
    let file = DemosFile {
        dt: 0.01,
        frames: vec!["world".into()],
        demos,
    };
    let settings = TrainingSettings {
        input: InputKind::Task,
        init: InitKind::Kmeans,
        seed: 1,
        ..TrainingSettings::with_components(6)
    };
    let model = train(&file, &settings, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((model.input.kind, model.input.dim), (InputKind::Task, 1));
    let rs = ReproduceSettings {
        steps: 300,
        ..ReproduceSettings::for_model(&model)
    };
    for o in [-0.7, -0.2, 0.3, 0.8] {
        let situation = Situation {
            frames: vec![vec![Frame::identity(2)]],
            input: Some(vec![DVector::from_element(1, o)]),
        };
        let repro = reproduce(&model, &situation, &[0.0, 0.0], &rs).unwrap();
        let err = distance(repro.attractor.last().unwrap(), &pose(o));
        println!(
            "task input o = {o}: attractor {:.1} mm from the demonstrated pose",
            err * 1e3
        );
        assert!(err < 0.02, "o = {o}: attractor {err} from the pose");
        assert!(distance(repro.x.last().unwrap(), repro.attractor.last().unwrap()) < 1e-3);
    }
    // A model driven by task variables refuses a situation without them.
    let no_input = Situation {
        frames: vec![vec![Frame::identity(2)]],
        input: None,
    };
    assert!(reproduce(&model, &no_input, &[0.0, 0.0], &rs).is_err());
}

fn sym_eigen(m: &[Vec<f64>]) -> Vec<f64> {
    let d = m.len();
    let mut e: Vec<f64> = DMatrix::from_fn(d, d, |r, c| m[r][c])
        .symmetric_eigen()
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(f64::total_cmp);
    e
}

#[test]
fn variable_stiffness_is_stiff_where_demos_agree_and_stays_in_range() {
    let task = ReachTask {
        dim: 2,
        demos: 8,
        distractor: false,
        seed: 21,
        ..ReachTask::default()
    };
    let model = train(
        &reach_demos(&task),
        &TrainingSettings::with_components(5),
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let (kp_min, kp_max) = (20.0, 400.0);
    let rs = ReproduceSettings {
        stiffness: Stiffness::Variable { kp_min, kp_max },
        steps: 400,
        ..ReproduceSettings::for_model(&model)
    };
    let s = random_situation(2, false, &mut Rng::seed(4));
    let repro = reproduce(&model, &situation_of(s.frames()), s.start.b.as_slice(), &rs).unwrap();
    let stiffness = repro
        .stiffness
        .as_ref()
        .expect("variable stiffness is recorded");
    for k in stiffness {
        let e = sym_eigen(k);
        assert!(
            e[0] >= kp_min - 1e-9 && e[e.len() - 1] <= kp_max + 1e-9,
            "eigenvalues {e:?}"
        );
    }
    // Stiffness follows precision: the step with the smallest attractor variance is stiffer
    // than the one with the largest.
    let det = |n: usize| DMatrix::from_fn(2, 2, |r, c| repro.attractor_cov[n][r][c]).determinant();
    let tight = (0..repro.t.len())
        .min_by(|&a, &b| det(a).total_cmp(&det(b)))
        .unwrap();
    let loose = (0..repro.t.len())
        .max_by(|&a, &b| det(a).total_cmp(&det(b)))
        .unwrap();
    let (et, el) = (sym_eigen(&stiffness[tight]), sym_eigen(&stiffness[loose]));
    println!("stiffness eigenvalues: tightest step {et:?}, loosest step {el:?}");
    assert!(et.iter().sum::<f64>() > el.iter().sum::<f64>());
    let miss = distance(repro.x.last().unwrap(), s.goal.b.as_slice());
    println!(
        "variable stiffness: ends {:.1} mm from the goal",
        miss * 1e3
    );
    assert!(miss < 0.03, "ends {miss} m from the goal");
}

#[test]
fn stochastic_reproductions_keep_the_variability_and_are_smooth() {
    let task = ReachTask {
        dim: 2,
        demos: 8,
        distractor: false,
        seed: 8,
        ..ReachTask::default()
    };
    let model = train(
        &reach_demos(&task),
        &TrainingSettings::with_components(5),
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let s = random_situation(2, false, &mut Rng::seed(6));
    let rs = ReproduceSettings {
        samples: 20,
        seed: 7,
        ..ReproduceSettings::for_model(&model)
    };
    let situation = situation_of(s.frames());
    let a = reproduce(&model, &situation, s.start.b.as_slice(), &rs).unwrap();
    let b = reproduce(&model, &situation, s.start.b.as_slice(), &rs).unwrap();
    assert_eq!(a, b, "same seed, same samples");
    let c = reproduce(
        &model,
        &situation,
        s.start.b.as_slice(),
        &ReproduceSettings { seed: 8, ..rs },
    )
    .unwrap();
    assert_ne!(a.samples, c.samples);
    assert_eq!(a.samples.len(), 20);
    // Offsets whitened by the GMR covariance have unit variance: mean squared Mahalanobis = D.
    let (mut sum, mut count, mut jump, mut spread) = (0.0, 0.0, 0.0f64, 0.0f64);
    for sample in &a.samples {
        for n in 0..a.t.len() {
            let cov = DMatrix::from_fn(2, 2, |r, c| a.attractor_cov[n][r][c]);
            let d = DVector::from_fn(2, |r, _| sample.attractor[n][r] - a.attractor[n][r]);
            sum += (d.transpose() * cov.try_inverse().unwrap() * &d)[0];
            count += 1.0;
            spread = spread.max(d.norm());
            if n > 0 {
                let prev =
                    DVector::from_fn(2, |r, _| sample.attractor[n - 1][r] - a.attractor[n - 1][r]);
                jump = jump.max((&d - &prev).norm());
            }
        }
    }
    let mean = sum / count;
    println!("stochastic: mean squared Mahalanobis {mean:.2} (D = 2), largest offset {spread:.4}, largest step change {jump:.5}");
    assert!((mean - 2.0).abs() < 0.5, "mean squared Mahalanobis {mean}");
    assert!(
        jump < 0.25 * spread,
        "the sampled offset is not smooth: step change {jump} vs offset {spread}"
    );
}
