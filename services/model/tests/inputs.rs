//! Driving inputs other than time, the input clamp, variable stiffness (with both covariance
//! forms), stochastic reproduction and training on a single demonstration, on synthetic data
//! generated here.

mod common;

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use skillspring_model::frame::Frame;
use skillspring_model::gmr::CovarianceForm;
use skillspring_model::model::TrainedModel;
use skillspring_model::offline::{
    reproduce, situation_from_file, world_components, ReproduceSettings, Situation,
};
use skillspring_model::rng::Rng;
use skillspring_model::stiffness::{Stiffness, StiffnessWorkspace};
use skillspring_model::synthetic::{
    random_situation, reach_demos, task_pose, task_variable_demos, task_variable_settings,
    ReachTask,
};
use skillspring_model::train::train;
use skillspring_proto::{
    Demo, DemosFile, FrameMatrix, FrameOffset, FrameSpec, FramesFile, InitKind, InputKind,
    ReproFile, TrainingSettings,
};

use common::log_pdf;
use skillspring_test_support::distance;

/// 2-D reaching demos without the distractor.
fn planar_reach(demos: usize, seed: u64) -> ReachTask {
    ReachTask {
        seed,
        ..ReachTask::two_frames(2, demos)
    }
}

#[test]
fn phase_driven_skill_reaches_new_goals() {
    let demos = reach_demos(&planar_reach(6, 5));
    let settings = TrainingSettings {
        input: InputKind::Phase,
        ..TrainingSettings::with_components(5)
    };
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(model.info.input.kind, InputKind::Phase);
    assert!(
        (model.info.input.phase_tau - 2.0).abs() < 1e-12,
        "tau is the mean demo duration"
    );
    let mut rs = ReproduceSettings::for_model(&model);
    rs.steps = 300;
    let mut rng = Rng::seed(99);
    for _ in 0..4 {
        let s = random_situation(2, false, &mut rng);
        let repro = reproduce(
            &model,
            &Situation::fixed(s.frames()),
            s.start.b.as_slice(),
            &rs,
        )
        .unwrap();
        let miss = distance(repro.x.last().unwrap(), s.goal.b.as_slice());
        println!("phase input: ends {:.1} mm from the goal", miss * 1e3);
        assert!(miss < 0.02, "ends {miss} m from the goal");
    }
}

/// The task-variable skill ([`task_variable_demos`]) demonstrated in one identity frame.
fn task_variable_model() -> TrainedModel {
    let identity = FrameSpec {
        a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
        b: FrameOffset::Constant(vec![0.0, 0.0]),
    };
    let file = task_variable_demos(&["world"], |_| vec![identity.clone()]);
    train(&file, &task_variable_settings(6), |_| {
        ControlFlow::Continue(())
    })
    .unwrap()
}

fn task_situation(o: f64) -> Situation {
    Situation {
        frames: vec![vec![Frame::identity(2)]],
        input: Some(vec![DVector::from_element(1, o)]),
    }
}

#[test]
fn task_variable_skill_follows_its_input() {
    let model = task_variable_model();
    assert_eq!(
        (model.info.input.kind, model.info.input.dim),
        (InputKind::Task, 1)
    );
    let rs = ReproduceSettings {
        steps: 300,
        ..ReproduceSettings::for_model(&model)
    };
    for o in [-0.7, -0.2, 0.3, 0.8] {
        let repro = reproduce(&model, &task_situation(o), &[0.0, 0.0], &rs).unwrap();
        let err = distance(repro.attractor.last().unwrap(), &task_pose(o));
        println!(
            "task input o = {o}: attractor {:.1} mm from the demonstrated pose",
            err * 1e3
        );
        assert!(err < 0.02, "o = {o}: attractor {err} from the pose");
        assert!(distance(repro.x.last().unwrap(), repro.attractor.last().unwrap()) < 1e-3);
    }
    // A model driven by task variables refuses a situation without them.
    let no_input = Situation::fixed([Frame::identity(2)]);
    assert!(reproduce(&model, &no_input, &[0.0, 0.0], &rs).is_err());
}

/// A task variable beyond the demonstrated range is read as the nearest demonstrated value:
/// the skill holds the pose at the edge instead of extrapolating the last component's
/// regression (at o = 1.6 the parabola is about 1 m away from the pose at o = 1).
#[test]
fn task_input_outside_the_training_range_is_clamped_to_it() {
    let model = task_variable_model();
    let (lo, hi) = (model.info.input.min[0], model.info.input.max[0]);
    println!("demonstrated o in [{lo:.4}, {hi:.4}]");
    assert!(lo > -1.05 && lo < -0.95 && hi > 0.95 && hi < 1.05);
    let rs = ReproduceSettings {
        steps: 300,
        ..ReproduceSettings::for_model(&model)
    };
    for (outside, edge) in [(1.6, hi), (3.0, hi), (-1.8, lo)] {
        let clamped = reproduce(&model, &task_situation(outside), &[0.0, 0.0], &rs).unwrap();
        let at_edge = reproduce(&model, &task_situation(edge), &[0.0, 0.0], &rs).unwrap();
        assert!(
            clamped.input.iter().all(|u| u[0] == edge),
            "o = {outside} was read as {:?}, not clamped to {edge}",
            clamped.input[0]
        );
        assert_eq!(clamped.attractor, at_edge.attractor, "o = {outside}");
        assert_eq!(clamped.x, at_edge.x, "o = {outside}");
        let from_edge_pose = distance(clamped.attractor.last().unwrap(), &task_pose(edge));
        let from_extrapolation = distance(clamped.attractor.last().unwrap(), &task_pose(outside));
        println!(
            "o = {outside}: attractor {:.1} mm from the pose at o = {edge:.3}, {:.0} mm from [o, o^2/2]",
            from_edge_pose * 1e3,
            from_extrapolation * 1e3
        );
        assert!(
            from_edge_pose < 0.02,
            "o = {outside}: {from_edge_pose} m from the edge pose"
        );
    }
}

/// A demonstrated shape: a half circle of radius 0.5, traversed at progress r in [0, 1].
fn half_circle(r: f64) -> Vec<f64> {
    let a = std::f64::consts::PI * r;
    vec![0.5 * a.cos(), 0.5 * a.sin()]
}

/// Static demos of the half circle (dx = ddx = 0: the attractor is the position), one per
/// duration, each sample `r = n / N` with 1 mm of noise, in one identity frame.
fn half_circle_demos(durations: &[f64]) -> DemosFile {
    let dt = 0.01;
    let mut rng = Rng::seed(17);
    let identity = FrameSpec {
        a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
        b: FrameOffset::Constant(vec![0.0, 0.0]),
    };
    let demos = durations
        .iter()
        .map(|&duration| {
            let n = (duration / dt).round() as usize;
            let x: Vec<Vec<f64>> = (1..=n)
                .map(|k| {
                    let p = half_circle(k as f64 / n as f64);
                    vec![p[0] + 1e-3 * rng.normal(), p[1] + 1e-3 * rng.normal()]
                })
                .collect();
            Demo {
                q: None,
                t: None,
                dx: Some(vec![vec![0.0, 0.0]; n]),
                ddx: Some(vec![vec![0.0, 0.0]; n]),
                x,
                input: None,
                frames: vec![identity.clone()],
            }
        })
        .collect();
    DemosFile {
        dt,
        frames: vec!["world".into()],
        demos,
    }
}

/// How far a reproduction's attractor strays from the demonstrated shape: the largest distance
/// from the half circle at the progress `r` the model's input stands for (time over the mean
/// duration, or `-ln(s) / alpha` of the phase), and the largest distance from the curve itself.
fn shape_errors(model: &TrainedModel, repro: &ReproFile) -> (f64, f64) {
    let (mut timed, mut off_curve) = (0.0f64, 0.0f64);
    for (u, y) in repro.input.iter().zip(&repro.attractor) {
        let r = match model.info.input.kind {
            InputKind::Phase => -u[0].ln() / model.info.input.phase_alpha,
            _ => u[0] / model.info.input.phase_tau,
        };
        timed = timed.max(distance(y, &half_circle(r.min(1.0))));
        off_curve = off_curve.max(((y[0] * y[0] + y[1] * y[1]).sqrt() - 0.5).abs());
    }
    (timed, off_curve)
}

/// The point of a phase input (Sec. IV): demos of one shape at different speeds line up in
/// phase (each demo's own duration is its tau), so the phase model keeps the shape where a
/// time model averages the demos' different positions at the same time and cuts inside the
/// curve; at equal speeds the two agree. k-means starts, 10 components: the phase
/// `exp(-alpha r)` crowds the second half of the motion into s < 0.1, which equal bins of s
/// would give one component. Measured: 9 mm and 5 mm for the phase model, 56 mm inside the
/// curve for the time model; 9 mm, 7 mm and 10 mm at equal speeds.
#[test]
fn phase_input_keeps_the_shape_of_demos_at_different_speeds_where_time_does_not() {
    let train_with = |durations: &[f64], input| {
        let settings = TrainingSettings {
            input,
            init: InitKind::Kmeans,
            ..TrainingSettings::with_components(10)
        };
        train(&half_circle_demos(durations), &settings, |_| {
            ControlFlow::Continue(())
        })
        .unwrap()
    };
    let situation = Situation::fixed([Frame::identity(2)]);
    let run = |model: &TrainedModel| {
        let rs = ReproduceSettings::for_model(model);
        let repro = reproduce(model, &situation, &half_circle(0.0), &rs).unwrap();
        let errors = shape_errors(model, &repro);
        (repro, errors)
    };

    let speeds = [1.5, 2.0, 2.5];
    let phase = train_with(&speeds, InputKind::Phase);
    let time = train_with(&speeds, InputKind::Time);
    assert!(
        (phase.info.input.phase_tau - 2.0).abs() < 1e-12,
        "tau: the mean duration"
    );
    let (_, (phase_timed, phase_off)) = run(&phase);
    let (_, (time_timed, time_off)) = run(&time);
    println!(
        "durations {speeds:?}: phase model {:.1} mm from the shape at its progress, {:.1} mm off \
         the curve; time model {:.1} mm and {:.1} mm",
        phase_timed * 1e3,
        phase_off * 1e3,
        time_timed * 1e3,
        time_off * 1e3
    );
    assert!(
        phase_timed < 0.015,
        "phase model {phase_timed} m from the shape at its progress"
    );
    assert!(phase_off < 0.01, "phase model {phase_off} m off the curve");
    assert!(
        time_off > 0.04 && time_off > 4.0 * phase_off,
        "the time model should cut inside the curve: {time_off} m (phase model {phase_off} m)"
    );

    let equal = [2.0, 2.0, 2.0];
    let (phase_repro, (phase_timed, _)) = run(&train_with(&equal, InputKind::Phase));
    let (time_repro, (time_timed, _)) = run(&train_with(&equal, InputKind::Time));
    let apart = phase_repro
        .attractor
        .iter()
        .zip(&time_repro.attractor)
        .map(|(a, b)| distance(a, b))
        .fold(0.0, f64::max);
    println!(
        "durations {equal:?}: phase model {:.1} mm, time model {:.1} mm from the shape, {:.1} mm \
         apart",
        phase_timed * 1e3,
        time_timed * 1e3,
        apart * 1e3
    );
    assert!(
        phase_timed < 0.015 && time_timed < 0.015 && apart < 0.015,
        "equal speeds: phase {phase_timed} m, time {time_timed} m from the shape, {apart} m apart"
    );
}

/// A reaching skill learned from one demonstration reproduces it in its own situation: the
/// attractor follows the demo's attractor samples (eq. 1) and the motion ends at the goal, for
/// time and phase input. Twice as long as the demo, the motion holds its final attractor
/// (time beyond the demonstrated range is clamped to it).
#[test]
fn a_single_demonstration_is_enough_to_reproduce_it() {
    let task = planar_reach(1, 12);
    let file = reach_demos(&task);
    let demo = &file.demos[0];
    let duration = task.samples as f64 * task.dt;
    let frames = FramesFile {
        frames: demo.frames.clone(),
        input: None,
    };
    for input in [InputKind::Time, InputKind::Phase] {
        let settings = TrainingSettings {
            input,
            ..TrainingSettings::with_components(5)
        };
        let model = train(&file, &settings, |_| ControlFlow::Continue(())).unwrap();
        assert!(
            (model.info.input.phase_tau - duration).abs() < 1e-12,
            "{input:?}: tau {} is not the demo's duration {duration}",
            model.info.input.phase_tau
        );
        let rs = ReproduceSettings {
            steps: 2 * task.samples,
            ..ReproduceSettings::for_model(&model)
        };
        let situation = situation_from_file(&frames, &model, rs.steps).unwrap();
        let repro = reproduce(&model, &situation, &demo.x[0], &rs).unwrap();
        let (kp, kv) = (model.info.kp, model.info.kv);
        let (mut worst, mut squares) = (0.0f64, 0.0);
        for n in 0..task.samples {
            let (x, dx, ddx) = (
                &demo.x[n],
                &demo.dx.as_ref().unwrap()[n],
                &demo.ddx.as_ref().unwrap()[n],
            );
            let y: Vec<f64> = (0..2)
                .map(|a| x[a] + dx[a] * kv / kp + ddx[a] / kp)
                .collect();
            let e = distance(&repro.attractor[n], &y);
            worst = worst.max(e);
            squares += e * e;
        }
        let rms = (squares / task.samples as f64).sqrt();
        let goal = demo.x.last().unwrap();
        let miss = distance(repro.x.last().unwrap(), goal);
        println!(
            "{input:?} from one demo: attractor {:.1} mm (rms), {:.1} mm (max) from the demo's, \
             ends {:.1} mm from its goal",
            rms * 1e3,
            worst * 1e3,
            miss * 1e3
        );
        assert!(
            rms < 0.01,
            "{input:?}: attractor {rms} m (rms) from the demo's"
        );
        assert!(
            worst < 0.03,
            "{input:?}: attractor {worst} m from the demo's"
        );
        assert!(miss < 0.01, "{input:?}: ends {miss} m from the goal");
        // Past the demo's end the input stays at the last demonstrated value.
        let held = task.samples - 1;
        for n in held..rs.steps {
            assert_eq!(repro.input[n], repro.input[held], "{input:?}: step {n}");
            assert_eq!(
                repro.attractor[n], repro.attractor[held],
                "{input:?}: step {n}"
            );
        }
    }
}

/// The world Gaussians of a model in a situation and their GMR (docs/method.md, item 6), computed
/// here with nalgebra alone, to check the reproducer's covariance and gains against.
struct WorldRegression {
    priors: Vec<f64>,
    mu: Vec<DVector<f64>>,
    sigma: Vec<DMatrix<f64>>,
    input_dim: usize,
}

impl WorldRegression {
    fn new(model: &TrainedModel, situation: &Situation) -> Self {
        let (mu, sigma) = world_components(model, situation).unwrap();
        WorldRegression {
            priors: model.gmm.priors.clone(),
            mu,
            sigma,
            input_dim: model.gmm.input_dim,
        }
    }

    /// `S_i = Sigma^y - Sigma^yu (Sigma^u)^-1 Sigma^uy`.
    fn conditional_covariance(&self, i: usize) -> DMatrix<f64> {
        let (u, v) = (self.input_dim, self.mu[i].len());
        let s = &self.sigma[i];
        let suu = s.view((0, 0), (u, u)).into_owned();
        let syu = s.view((u, 0), (v - u, u)).into_owned();
        let syy = s.view((u, u), (v - u, v - u)).into_owned();
        let s = syy - &syu * suu.try_inverse().unwrap() * syu.transpose();
        (&s + s.transpose()) * 0.5
    }

    /// `h_i(u) ∝ pi_i N(u | mu_i^u, Sigma_i^u)`.
    fn activations(&self, u: &[f64]) -> Vec<f64> {
        let ui = self.input_dim;
        let x = DVector::from_column_slice(u);
        let log_h: Vec<f64> = (0..self.priors.len())
            .map(|i| {
                let mu = self.mu[i].rows(0, ui).into_owned();
                let sigma = self.sigma[i].view((0, 0), (ui, ui)).into_owned();
                self.priors[i].ln() + log_pdf(&x, &mu, &sigma)
            })
            .collect();
        let m = log_h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = log_h.iter().map(|l| (l - m).exp()).sum();
        log_h.iter().map(|l| (l - m).exp() / total).collect()
    }

    /// The bounds `q_min`, `q_max` of the precision eigenvalues `1 / l` over the components'
    /// conditional covariances (docs/method.md, item 7).
    fn precision_bounds(&self) -> (f64, f64) {
        let mut bounds = (f64::INFINITY, 0.0f64);
        for i in 0..self.priors.len() {
            for l in self
                .conditional_covariance(i)
                .symmetric_eigen()
                .eigenvalues
                .iter()
            {
                bounds = (bounds.0.min(1.0 / l), bounds.1.max(1.0 / l));
            }
        }
        bounds
    }
}

/// docs/method.md, item 7: with `cov = V diag(l) V^T`, `K^P = V diag(k) V^T`,
/// `k_d = kp_min + (kp_max - kp_min) (1/l_d - q_min) / (q_max - q_min)` clamped to
/// `[kp_min, kp_max]`, and `K^V = V diag(2 sqrt(k)) V^T`.
fn expected_gains(
    cov: &DMatrix<f64>,
    (q_min, q_max): (f64, f64),
    (kp_min, kp_max): (f64, f64),
) -> (DMatrix<f64>, DMatrix<f64>) {
    let eig = cov.clone().symmetric_eigen();
    let k = eig.eigenvalues.map(|l| {
        (kp_min + (kp_max - kp_min) * (1.0 / l - q_min) / (q_max - q_min)).clamp(kp_min, kp_max)
    });
    let v = &eig.eigenvectors;
    let kp = v * DMatrix::from_diagonal(&k) * v.transpose();
    let kv = v * DMatrix::from_diagonal(&k.map(|k| 2.0 * k.sqrt())) * v.transpose();
    (kp, kv)
}

fn matrix(rows: &[Vec<f64>]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), rows.len(), |r, c| rows[r][c])
}

fn rotation(angle: f64) -> DMatrix<f64> {
    let (s, c) = angle.sin_cos();
    DMatrix::from_row_slice(2, 2, &[c, -s, s, c])
}

fn relative_difference(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).amax() / b.amax()
}

/// The variable-stiffness map on numbers worked by hand. Components' conditional covariances
/// with eigenvalues {0.01, 0.04} and {0.02, 0.1} give precisions {100, 25, 50, 10}, so
/// q_min = 10, q_max = 100. With kp in [20, 400], a covariance with eigenvalues 0.02 and 0.05
/// (precisions 50 and 20) gets stiffnesses 20 + 380 * 40/90 = 188.9 and 20 + 380 * 10/90 =
/// 62.2 along the same axes; precisions beyond the bounds are clamped to kp_min and kp_max.
#[test]
fn variable_stiffness_maps_a_known_covariance_to_known_gains() {
    let spectral = |angle: f64, l: [f64; 2]| {
        let r = rotation(angle);
        &r * DMatrix::from_diagonal(&DVector::from_column_slice(&l)) * r.transpose()
    };
    let mut ws = StiffnessWorkspace::new(2);
    ws.update_bounds(&[spectral(0.7, [0.01, 0.04]), spectral(-0.2, [0.02, 0.1])]);
    let (q_min, q_max) = ws.bounds();
    assert!(
        (q_min - 10.0).abs() < 1e-9 && (q_max - 100.0).abs() < 1e-9,
        "{q_min}, {q_max}"
    );
    let stiffness = Stiffness::Variable {
        kp_min: 20.0,
        kp_max: 400.0,
    };
    let (k1, k2): (f64, f64) = (20.0 + 380.0 * 40.0 / 90.0, 20.0 + 380.0 * 10.0 / 90.0);
    for (cov, kp_diag, axes) in [
        (spectral(0.3, [0.02, 0.05]), [k1, k2], rotation(0.3)),
        // Precision 200 > q_max and 1 < q_min: clamped.
        (spectral(1.1, [0.005, 1.0]), [400.0f64, 20.0], rotation(1.1)),
    ] {
        let (mut kp, mut kv) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
        ws.gains(stiffness, &cov, &mut kp, &mut kv);
        let along = |k: [f64; 2]| {
            &axes * DMatrix::from_diagonal(&DVector::from_column_slice(&k)) * axes.transpose()
        };
        let kv_diag = [2.0 * kp_diag[0].sqrt(), 2.0 * kp_diag[1].sqrt()];
        let (ekp, ekv) = (along(kp_diag), along(kv_diag));
        println!(
            "K^P = {:.3?}, K^V = {:.3?} (row-major)",
            kp.transpose().as_slice(),
            kv.transpose().as_slice()
        );
        assert!(relative_difference(&kp, &ekp) < 1e-12, "K^P {kp} vs {ekp}");
        assert!(relative_difference(&kv, &ekv) < 1e-12, "K^V {kv} vs {ekv}");
    }
}

/// Checks every step of a variable-stiffness reproduction: `K^P` is the map of docs/method.md, item 7
/// applied to the recorded attractor covariance with the situation's precision bounds, and the
/// recorded acceleration is eq. (1) with `K^V = 2 (K^P)^(1/2)` from the state before the step.
// `n` is the step, read from several of the recording's columns (and `n - 1` from two).
#[allow(clippy::needless_range_loop)]
fn assert_variable_gains(
    model: &TrainedModel,
    situation: &Situation,
    x0: &[f64],
    repro: &ReproFile,
    range: (f64, f64),
) {
    let bounds = WorldRegression::new(model, situation).precision_bounds();
    let stiffness = repro
        .stiffness
        .as_ref()
        .expect("variable stiffness is recorded");
    let (mut worst_kp, mut worst_ddx) = (0.0f64, 0.0f64);
    for n in 0..repro.t.len() {
        let (kp, kv) = expected_gains(&matrix(&repro.attractor_cov[n]), bounds, range);
        worst_kp = worst_kp.max(relative_difference(&matrix(&stiffness[n]), &kp));
        let (x, dx) = if n == 0 {
            (DVector::from_column_slice(x0), DVector::zeros(x0.len()))
        } else {
            (
                DVector::from_column_slice(&repro.x[n - 1]),
                DVector::from_column_slice(&repro.dx[n - 1]),
            )
        };
        let y = DVector::from_column_slice(&repro.attractor[n]);
        let ddx = &kp * (y - &x) - &kv * &dx;
        let scale = (&kp * (DVector::from_column_slice(&repro.attractor[n]) - &x)).amax()
            + (&kv * &dx).amax();
        worst_ddx = worst_ddx
            .max((ddx - DVector::from_column_slice(&repro.ddx[n])).amax() / scale.max(1e-300));
    }
    println!("K^P within {worst_kp:.1e} of the map, ddx within {worst_ddx:.1e} of eq. (1)");
    assert!(
        worst_kp < 1e-9,
        "K^P is {worst_kp} (relative) from the map of docs/method.md, item 7"
    );
    assert!(
        worst_ddx < 1e-9,
        "ddx is {worst_ddx} (relative) from eq. (1) with K^V = 2 sqrt(K^P)"
    );
}

fn sym_eigen(m: &[Vec<f64>]) -> Vec<f64> {
    let mut e: Vec<f64> = matrix(m)
        .symmetric_eigen()
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(f64::total_cmp);
    e
}

fn reach_model(seed: u64) -> TrainedModel {
    train(
        &reach_demos(&planar_reach(8, seed)),
        &TrainingSettings::with_components(5),
        |_| ControlFlow::Continue(()),
    )
    .unwrap()
}

#[test]
fn variable_stiffness_follows_the_attractor_covariance_and_reaches_the_goal() {
    let model = reach_model(21);
    let range = (20.0, 400.0);
    let rs = ReproduceSettings {
        stiffness: Stiffness::Variable {
            kp_min: range.0,
            kp_max: range.1,
        },
        steps: 400,
        ..ReproduceSettings::for_model(&model)
    };
    let s = random_situation(2, false, &mut Rng::seed(4));
    let situation = Situation::fixed(s.frames());
    let repro = reproduce(&model, &situation, s.start.b.as_slice(), &rs).unwrap();
    assert_variable_gains(&model, &situation, s.start.b.as_slice(), &repro, range);
    let stiffness = repro.stiffness.as_ref().unwrap();
    // Stiffness follows precision: the step with the smallest attractor variance is stiffer
    // than the one with the largest.
    let det = |n: usize| matrix(&repro.attractor_cov[n]).determinant();
    let tight = (0..repro.t.len())
        .min_by(|&a, &b| det(a).total_cmp(&det(b)))
        .unwrap();
    let loose = (0..repro.t.len())
        .max_by(|&a, &b| det(a).total_cmp(&det(b)))
        .unwrap();
    let (et, el) = (sym_eigen(&stiffness[tight]), sym_eigen(&stiffness[loose]));
    println!("stiffness eigenvalues: tightest step {et:?}, loosest step {el:?}");
    assert!(et.iter().sum::<f64>() > 2.0 * el.iter().sum::<f64>());
    let miss = distance(repro.x.last().unwrap(), s.goal.b.as_slice());
    println!(
        "variable stiffness: ends {:.1} mm from the goal",
        miss * 1e3
    );
    assert!(miss < 0.03, "ends {miss} m from the goal");
}

/// The paper's covariance `sum_i h_i^2 S_i` (docs/method.md, item 6) with variable stiffness: the
/// recorded covariance is that sum (plus the 1e-8 I of GMR), never larger than the
/// moment-matched one, the gains follow the map of item 7 from it, and so the spring is at
/// least as stiff along every axis (sorted eigenvalues of K^P) as with the moment-matched form.
#[test]
fn paper_covariance_with_variable_stiffness_is_sum_of_squared_activations() {
    let model = reach_model(21);
    let range = (20.0, 400.0);
    let s = random_situation(2, false, &mut Rng::seed(4));
    let situation = Situation::fixed(s.frames());
    let variable = |covariance| ReproduceSettings {
        stiffness: Stiffness::Variable {
            kp_min: range.0,
            kp_max: range.1,
        },
        covariance,
        steps: 400,
        ..ReproduceSettings::for_model(&model)
    };
    let x0 = s.start.b.as_slice();
    let paper = reproduce(&model, &situation, x0, &variable(CovarianceForm::Paper)).unwrap();
    let matched = reproduce(
        &model,
        &situation,
        x0,
        &variable(CovarianceForm::MomentMatched),
    )
    .unwrap();
    let world = WorldRegression::new(&model, &situation);
    let conditional: Vec<DMatrix<f64>> = (0..model.gmm.components())
        .map(|i| world.conditional_covariance(i))
        .collect();
    let mut worst = 0.0f64;
    for n in 0..paper.t.len() {
        let h = world.activations(&paper.input[n]);
        let mut expected = DMatrix::identity(2, 2) * 1e-8;
        for (h, s) in h.iter().zip(&conditional) {
            expected += s * (h * h);
        }
        worst = worst.max(relative_difference(
            &matrix(&paper.attractor_cov[n]),
            &expected,
        ));
        assert!(
            matrix(&paper.attractor_cov[n]).trace()
                <= matrix(&matched.attractor_cov[n]).trace() + 1e-12,
            "step {n}: the paper form exceeds the moment-matched covariance"
        );
    }
    println!("paper covariance within {worst:.1e} (relative) of sum_i h_i^2 S_i + 1e-8 I");
    assert!(
        worst < 1e-9,
        "paper covariance is {worst} from sum_i h_i^2 S_i"
    );
    assert_variable_gains(&model, &situation, x0, &paper, range);
    assert_variable_gains(&model, &situation, x0, &matched, range);
    let (kp_paper, kp_matched) = (paper.stiffness.unwrap(), matched.stiffness.unwrap());
    let (mut paper_trace, mut matched_trace) = (0.0, 0.0);
    for n in 0..paper.t.len() {
        let (a, b) = (sym_eigen(&kp_paper[n]), sym_eigen(&kp_matched[n]));
        assert!(
            a.iter().zip(&b).all(|(a, b)| *a >= b - 1e-8 * range.1),
            "step {n}: paper K^P {a:?} softer than moment-matched {b:?}"
        );
        paper_trace += a.iter().sum::<f64>() / paper.t.len() as f64;
        matched_trace += b.iter().sum::<f64>() / paper.t.len() as f64;
    }
    println!("mean trace of K^P: paper {paper_trace:.1}, moment-matched {matched_trace:.1}");
    assert!(paper_trace > matched_trace);
    let miss = distance(paper.x.last().unwrap(), s.goal.b.as_slice());
    assert!(miss < 0.03, "ends {miss} m from the goal");
}

/// Stochastic reproductions (docs/method.md, item 10): the attractor offsets `y_s - y_hat` at each
/// step must be distributed as N(0, Sigma_hat), Sigma_hat the recorded attractor covariance.
/// 4 seeds of 1000 samples (M = 4000); whitened by Sigma_hat (`z = L^-1 (y_s - y_hat)`,
/// `L L^T = Sigma_hat`, L from nalgebra), their sample mean must be 0 and their sample
/// covariance the identity within 5 standard errors at every step (`sqrt(1/M)` for the mean
/// and the off-diagonal, `sqrt(2/M)` = 0.022 on the diagonal). Averaged over the motion the
/// variances must be within 0.07 of 1: one sample's noise is correlated over about 70 of the
/// 200 steps (a Gaussian kernel of 20 steps), so the average holds only about 3 independent
/// draws and its standard error is about 0.013. Same seed, same paths; smooth.
#[test]
fn stochastic_reproductions_keep_the_variability_and_are_smooth() {
    let model = reach_model(8);
    let s = random_situation(2, false, &mut Rng::seed(6));
    const PER_SEED: usize = 1000;
    let rs = ReproduceSettings {
        samples: PER_SEED,
        seed: 7,
        ..ReproduceSettings::for_model(&model)
    };
    let situation = Situation::fixed(s.frames());
    let a = reproduce(&model, &situation, s.start.b.as_slice(), &rs).unwrap();
    let b = reproduce(&model, &situation, s.start.b.as_slice(), &rs).unwrap();
    assert_eq!(a, b, "same seed, same samples");
    let others: Vec<ReproFile> = [8, 9, 10]
        .iter()
        .map(|&seed| {
            reproduce(
                &model,
                &situation,
                s.start.b.as_slice(),
                &ReproduceSettings { seed, ..rs },
            )
            .unwrap()
        })
        .collect();
    assert_ne!(a.samples, others[0].samples);
    assert_eq!(a.samples.len(), PER_SEED);
    for o in &others {
        assert_eq!(
            o.attractor, a.attractor,
            "the mean reproduction does not depend on the seed"
        );
    }
    let samples: Vec<_> = a
        .samples
        .iter()
        .chain(others.iter().flat_map(|o| &o.samples))
        .collect();

    let m = samples.len() as f64;
    let (se_diag, se_off) = ((2.0 / m).sqrt(), (1.0 / m).sqrt());
    let steps = a.t.len();
    let (mut mean_var, mut mean_cross) = ([0.0; 2], 0.0);
    let mut worst_se = 0.0f64;
    for n in 0..steps {
        let l = matrix(&a.attractor_cov[n]).cholesky().unwrap().l();
        let y_hat = DVector::from_column_slice(&a.attractor[n]);
        let (mut sum, mut outer) = (DVector::zeros(2), DMatrix::zeros(2, 2));
        for sample in &samples {
            let offset = DVector::from_column_slice(&sample.attractor[n]) - &y_hat;
            let z = l.solve_lower_triangular(&offset).unwrap();
            outer += &z * z.transpose();
            sum += z;
        }
        let mean = sum / m;
        let cov = outer / m;
        worst_se = worst_se
            .max(mean.amax() / se_off)
            .max((cov[(0, 0)] - 1.0).abs() / se_diag)
            .max((cov[(1, 1)] - 1.0).abs() / se_diag)
            .max(cov[(0, 1)].abs() / se_off);
        mean_var[0] += cov[(0, 0)] / steps as f64;
        mean_var[1] += cov[(1, 1)] / steps as f64;
        mean_cross += cov[(0, 1)] / steps as f64;
    }
    println!(
        "whitened offsets over {m} samples: worst step {worst_se:.2} standard errors from N(0, I); \
         mean variances {:.3}, {:.3}, mean cross-covariance {mean_cross:.3}",
        mean_var[0], mean_var[1]
    );
    assert!(
        worst_se < 5.0,
        "a step's offsets are {worst_se} standard errors from N(0, Sigma_hat)"
    );
    assert!(
        (mean_var[0] - 1.0).abs() < 0.07 && (mean_var[1] - 1.0).abs() < 0.07,
        "whitened variances {mean_var:?} over the motion"
    );
    assert!(
        mean_cross.abs() < 0.07,
        "whitened cross-covariance {mean_cross} over the motion"
    );

    // Smooth: the offset changes little from step to step compared with its size.
    let (mut jump, mut spread) = (0.0f64, 0.0f64);
    for sample in a.samples.iter().take(20) {
        for n in 0..steps {
            let d = distance(&sample.attractor[n], &a.attractor[n]);
            spread = spread.max(d);
            if n > 0 {
                let step: Vec<f64> = (0..2)
                    .map(|r| {
                        (sample.attractor[n][r] - a.attractor[n][r])
                            - (sample.attractor[n - 1][r] - a.attractor[n - 1][r])
                    })
                    .collect();
                jump = jump.max(distance(&step, &[0.0, 0.0]));
            }
        }
    }
    println!("largest offset {spread:.4}, largest step change {jump:.5}");
    assert!(
        jump < 0.25 * spread,
        "the sampled offset is not smooth: step change {jump} vs offset {spread}"
    );
}
