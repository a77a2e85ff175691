//! EM recovers a known mixture: a plain GMM over `[t; y]` (one identity frame) sampled from known
//! parameters, and a TP-GMM whose informative frame moves at every sample (a demos file with
//! per-sample `A` and `b`).

mod common;

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use serde_json::json;
use skillspring_model::demos::TrainingData;
use skillspring_model::em::{
    e_step, fit, init_kmeans, init_time_based, EmFit, EmParams, EmWorkspace,
};
use skillspring_model::gmm::TpGmm;
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_model::train::{fit_prepared, prepare};
use skillspring_proto::{DemosFile, FrameMatrix, FrameOffset, TrainingSettings};

use common::{log_pdf, relative_error, sample_gaussian, sample_moments};

const SAMPLES: usize = 3000;

/// The stopping rule and regularisation of the EM runs on the sampled mixture.
const EM_PARAMS: EmParams = EmParams {
    reg: 1e-8,
    tol: 1e-5,
    min_iter: 5,
    max_iter: 100,
};

/// The mixture to recover: 3 components over `[t; y1; y2]`, means 6-20 standard deviations
/// apart, correlated covariances, unequal priors.
fn truth() -> (Vec<f64>, Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
    let priors = vec![0.2, 0.3, 0.5];
    let mu = vec![
        DVector::from_column_slice(&[0.2, -1.0, 0.5]),
        DVector::from_column_slice(&[0.5, 1.0, -0.5]),
        DVector::from_column_slice(&[0.8, 0.0, 1.5]),
    ];
    let factors = [
        [[0.05, 0.0, 0.0], [0.02, 0.10, 0.0], [-0.01, 0.03, 0.08]],
        [[0.04, 0.0, 0.0], [-0.03, 0.12, 0.0], [0.0, -0.05, 0.06]],
        [[0.06, 0.0, 0.0], [0.01, 0.07, 0.0], [0.02, 0.04, 0.11]],
    ];
    let sigma = factors
        .iter()
        .map(|b| {
            let b = DMatrix::from_fn(3, 3, |r, c| b[r][c]);
            &b * b.transpose()
        })
        .collect();
    (priors, mu, sigma)
}

/// Samples with their true component.
fn sample_mixture(seed: u64) -> (DMatrix<f64>, Vec<usize>) {
    let (priors, mu, sigma) = truth();
    let chol: Vec<DMatrix<f64>> = sigma
        .iter()
        .map(|s| s.clone().cholesky().unwrap().l())
        .collect();
    let mut rng = Rng::seed(seed);
    let mut x = DMatrix::zeros(3, SAMPLES);
    let mut labels = Vec::with_capacity(SAMPLES);
    for n in 0..SAMPLES {
        let r = rng.uniform();
        let i = if r < priors[0] {
            0
        } else if r < priors[0] + priors[1] {
            1
        } else {
            2
        };
        x.set_column(n, &sample_gaussian(&mut rng, &mu[i], &chol[i]));
        labels.push(i);
    }
    (x, labels)
}

fn one_frame_data(x: DMatrix<f64>) -> TrainingData {
    TrainingData {
        input_dim: 1,
        out_dim: 2,
        demo_lengths: vec![x.ncols()],
        local: vec![x],
    }
}

/// EM with [`EM_PARAMS`] on `data` from the 3-component k-means start (seed 3).
fn fit_from_kmeans(data: &TrainingData) -> EmFit {
    let init = init_kmeans(data, 3, 1e-4, 3).unwrap();
    fit(data, init, &EM_PARAMS, |_| ControlFlow::Continue(())).unwrap()
}

/// For every true mean, the fitted component whose mean (in `frame`) is nearest; panics unless
/// this is a one-to-one matching.
fn match_components(gmm: &TpGmm, frame: usize, true_mu: &[DVector<f64>]) -> Vec<usize> {
    let matching: Vec<usize> = true_mu
        .iter()
        .map(|m| {
            (0..gmm.components())
                .min_by(|&a, &b| {
                    (&gmm.mu[a][frame] - m)
                        .norm()
                        .total_cmp(&(&gmm.mu[b][frame] - m).norm())
                })
                .unwrap()
        })
        .collect();
    let mut sorted = matching.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(
        sorted.len(),
        true_mu.len(),
        "matching {matching:?} is not one-to-one"
    );
    matching
}

/// pbdlib's stopping rule, checked on the history: iteration n (1-based) stops the EM when
/// `n > min_iter` and (`LL_n - LL_{n-1} < tol` or `n == max_iter - 1`); the fit must have run
/// exactly up to the first such n.
fn assert_stopping_rule(fit: &EmFit, params: &EmParams) {
    let stops = |n: usize| {
        let gain = fit.history[n - 1] - fit.history[n - 2];
        n > params.min_iter && (gain < params.tol || n == params.max_iter - 1)
    };
    assert_eq!(fit.iterations, fit.history.len());
    let last = fit.iterations;
    assert!(last > params.min_iter, "stopped at {last} <= min_iter");
    for n in (params.min_iter + 1)..last {
        assert!(
            !stops(n),
            "the rule held at iteration {n} but EM went on to {last}"
        );
    }
    assert!(
        stops(last),
        "EM stopped at {last} although the rule does not hold there"
    );
    assert_eq!(fit.log_likelihood, fit.history[last - 1]);
}

fn assert_non_decreasing(history: &[f64]) {
    for (n, w) in history.windows(2).enumerate() {
        assert!(
            w[1] >= w[0] - 1e-9,
            "log-likelihood fell from {} to {} at iteration {}",
            w[0],
            w[1],
            n + 2
        );
    }
}

#[test]
fn em_recovers_a_known_three_component_mixture() {
    let (true_priors, true_mu, true_sigma) = truth();
    let (x, labels) = sample_mixture(11);
    let data = one_frame_data(x.clone());
    let fit = fit_from_kmeans(&data);
    println!("iterations {}, history {:?}", fit.iterations, fit.history);
    assert_eq!(fit.reseeded, 0, "no component collapses in a normal run");
    assert_non_decreasing(&fit.history);
    assert_stopping_rule(&fit, &EM_PARAMS);

    let matching = match_components(&fit.gmm, 0, &true_mu);
    let n = SAMPLES as f64;
    let (mut worst_prior, mut worst_mean, mut worst_cov) = (0.0f64, 0.0f64, 0.0f64);
    for (t, &i) in matching.iter().enumerate() {
        // Four standard errors of the estimates from `pi N` samples: the sampling noise, which
        // a correct EM cannot beat and must not exceed.
        let count = true_priors[t] * n;
        let prior_se = (true_priors[t] * (1.0 - true_priors[t]) / n).sqrt();
        let prior_err = (fit.gmm.priors[i] - true_priors[t]).abs();
        assert!(
            prior_err < 4.0 * prior_se,
            "prior {t}: off by {prior_err:.4}, se {prior_se:.4}"
        );
        worst_prior = worst_prior.max(prior_err / prior_se);
        let (mu, sigma) = (&fit.gmm.mu[i][0], &fit.gmm.sigma[i][0]);
        let s = &true_sigma[t];
        for a in 0..3 {
            let se = (s[(a, a)] / count).sqrt();
            let err = (mu[a] - true_mu[t][a]).abs();
            assert!(
                err < 4.0 * se,
                "mean {t}[{a}]: off by {err:.2e}, se {se:.2e}"
            );
            worst_mean = worst_mean.max(err / se);
            for b in 0..3 {
                // Var of a sample covariance entry: (S_aa S_bb + S_ab^2) / n.
                let se = ((s[(a, a)] * s[(b, b)] + s[(a, b)].powi(2)) / count).sqrt();
                let err = (sigma[(a, b)] - s[(a, b)]).abs();
                assert!(
                    err < 4.0 * se,
                    "sigma {t}[{a},{b}]: off by {err:.2e}, se {se:.2e}"
                );
                worst_cov = worst_cov.max(err / se);
            }
        }
    }
    println!(
        "worst errors in standard errors: priors {worst_prior:.2}, means {worst_mean:.2}, \
         covariances {worst_cov:.2}"
    );

    // The clusters are so far apart that EM's responsibilities are 0 or 1 to rounding: its fixed
    // point is the moments of the true labels (plus reg I), far tighter than the sampling noise.
    let mut oracle_err = 0.0f64;
    for (t, &i) in matching.iter().enumerate() {
        let cols: Vec<usize> = (0..SAMPLES).filter(|&c| labels[c] == t).collect();
        let (mean, cov) = sample_moments(&x, &cols);
        let cov = cov + DMatrix::identity(3, 3) * EM_PARAMS.reg;
        let prior = cols.len() as f64 / n;
        oracle_err = oracle_err
            .max((fit.gmm.priors[i] - prior).abs())
            .max((&fit.gmm.mu[i][0] - mean).amax())
            .max(relative_error(&fit.gmm.sigma[i][0], &cov));
    }
    println!("max difference from the labelled moments: {oracle_err:.2e}");
    assert!(
        oracle_err < 1e-9,
        "EM is {oracle_err:.2e} from the labelled moments"
    );

    // EM is a maximum-likelihood estimate: it must score at least the true parameters on the same
    // data, and not by more than a few times the expected overfit (n_params / 2N = 0.005).
    let true_gmm = TpGmm {
        mu_q: None,
        priors: true_priors,
        mu: true_mu.iter().map(|m| vec![m.clone()]).collect(),
        sigma: true_sigma.iter().map(|s| vec![s.clone()]).collect(),
        input_dim: 1,
    };
    let mut log_gamma = DMatrix::zeros(3, SAMPLES);
    let true_ll = e_step(&data, &true_gmm, &mut log_gamma, 0).unwrap();
    let gain = fit.log_likelihood - true_ll;
    println!(
        "mean log-likelihood: fit {:.5}, truth {true_ll:.5}",
        fit.log_likelihood
    );
    assert!(gain > -1e-9 && gain < 0.03, "fit - truth = {gain:.2e}");
}

#[test]
fn em_stops_by_pbdlibs_rule_at_either_bound() {
    let (x, _) = sample_mixture(5);
    let data = one_frame_data(x);
    let init = init_kmeans(&data, 3, 1e-4, 0).unwrap();
    // tol = -inf never stops on the gain: the cap at max_iter - 1 must end it.
    let capped = EmParams {
        reg: 1e-8,
        tol: f64::NEG_INFINITY,
        min_iter: 2,
        max_iter: 9,
    };
    let fit_capped = fit(&data, init.clone(), &capped, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(fit_capped.iterations, 8);
    assert_stopping_rule(&fit_capped, &capped);
    assert_non_decreasing(&fit_capped.history);
    // An infinite tol stops as soon as allowed: at min_iter + 1.
    let eager = EmParams {
        tol: f64::INFINITY,
        min_iter: 4,
        ..capped
    };
    let fit_eager = fit(&data, init, &eager, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(fit_eager.iterations, 5);
    assert_stopping_rule(&fit_eager, &eager);
    // Both ran the same EM from the same start.
    assert_eq!(fit_eager.history[..], fit_capped.history[..5]);
}

/// Local Gaussians of the moving frame: three segments in time, means 20+ standard deviations
/// apart in y.
fn segment_truth() -> (Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
    let mu = vec![
        DVector::from_column_slice(&[-0.3, 0.1]),
        DVector::from_column_slice(&[0.2, 0.4]),
        DVector::from_column_slice(&[0.0, -0.3]),
    ];
    let factors = [
        [0.010, 0.0, 0.004, 0.008],
        [0.006, 0.0, -0.003, 0.012],
        [0.015, 0.0, 0.0, 0.005],
    ];
    let sigma = factors
        .iter()
        .map(|b| {
            let b = DMatrix::from_row_slice(2, 2, b);
            &b * b.transpose()
        })
        .collect();
    (mu, sigma)
}

#[test]
fn tp_gmm_em_recovers_the_local_gaussians_of_a_frame_that_moves_every_sample() {
    const DEMOS: usize = 3;
    const PER_DEMO: usize = 300;
    const SEGMENT: usize = PER_DEMO / 3;
    let dt = 0.01;
    let (seg_mu, seg_sigma) = segment_truth();
    let seg_chol: Vec<DMatrix<f64>> = seg_sigma
        .iter()
        .map(|s| s.clone().cholesky().unwrap().l())
        .collect();
    let mut rng = Rng::seed(21);
    let mut local = Vec::new();
    let mut segment_of = Vec::new();
    let mut demos = Vec::new();
    for d in 0..DEMOS {
        let (mut x, mut zeros, mut a_poses, mut b_poses) = (vec![], vec![], vec![], vec![]);
        let phase = d as f64 * 2.0;
        for n in 0..PER_DEMO {
            let seg = n / SEGMENT;
            let y = sample_gaussian(&mut rng, &seg_mu[seg], &seg_chol[seg]);
            // The frame turns, stretches, flips its second axis in the last demo, and travels
            // along a circle of 2 m.
            let s = (n + 1) as f64 * dt;
            let angle = phase + 1.5 * s;
            let (sn, cs) = angle.sin_cos();
            let (sx, sy) = (1.0 + 0.5 * s, if d == 2 { -0.7 } else { 0.7 });
            let a = DMatrix::from_row_slice(2, 2, &[cs * sx, -sn * sy, sn * sx, cs * sy]);
            let b = DVector::from_column_slice(&[2.0 * (phase + s).cos(), 2.0 * (phase + s).sin()]);
            let world = &a * &y + &b;
            x.push(vec![world[0], world[1]]);
            zeros.push(vec![0.0, 0.0]);
            a_poses.push(vec![vec![a[(0, 0)], a[(0, 1)]], vec![a[(1, 0)], a[(1, 1)]]]);
            b_poses.push(vec![b[0], b[1]]);
            local.push((s, y));
            segment_of.push(seg);
        }
        // dx = ddx = 0 make the attractor samples the positions themselves (eq. 1).
        demos.push(json!({
            "x": x, "dx": zeros, "ddx": zeros,
            "frames": [
                {"A": [[1.0, 0.0], [0.0, 1.0]], "b": [0.0, 0.0]},
                {"A": a_poses, "b": b_poses}
            ]
        }));
    }
    let text = json!({"dt": dt, "frames": ["world", "object"], "demos": demos}).to_string();
    let file: DemosFile = serde_json::from_str(&text).unwrap();
    assert!(matches!(file.demos[0].frames[1].a, FrameMatrix::Moving(_)));
    assert!(matches!(file.demos[0].frames[1].b, FrameOffset::Moving(_)));
    assert!(matches!(
        file.demos[0].frames[0].a,
        FrameMatrix::Constant(_)
    ));

    let settings = TrainingSettings::with_components(3);
    let prepared = prepare(&file, &settings).unwrap();
    // The projection into the moving frame undoes each sample's own pose.
    let n = DEMOS * PER_DEMO;
    assert_eq!(prepared.data.samples(), n);
    let mut projection_err = 0.0f64;
    for (c, (t, y)) in local.iter().enumerate() {
        let col = prepared.data.local[1].column(c);
        assert!((col[0] - t).abs() < 1e-12);
        projection_err = projection_err.max((col.rows(1, 2) - y).amax());
    }
    println!("max |A_n^-1 (x_n - b_n) - y_n| = {projection_err:.2e}");
    assert!(projection_err < 1e-12);

    let fit = fit_prepared(&prepared, |_| ControlFlow::Continue(())).unwrap();
    assert_non_decreasing(&fit.history);
    let params = EmParams {
        reg: settings.reg,
        tol: settings.tol,
        min_iter: settings.min_iter,
        max_iter: settings.max_iter,
    };
    assert_stopping_rule(&fit, &params);

    let x1 = &prepared.data.local[1];
    let means: Vec<DVector<f64>> = (0..3)
        .map(|seg| {
            let cols: Vec<usize> = (0..n).filter(|&c| segment_of[c] == seg).collect();
            sample_moments(x1, &cols).0
        })
        .collect();
    let matching = match_components(&fit.gmm, 1, &means);
    let mut oracle_err = 0.0f64;
    for (seg, &i) in matching.iter().enumerate() {
        let cols: Vec<usize> = (0..n).filter(|&c| segment_of[c] == seg).collect();
        let (mean, cov) = sample_moments(x1, &cols);
        let cov = cov + DMatrix::identity(3, 3) * settings.reg;
        let count = cols.len() as f64;
        oracle_err = oracle_err
            .max((fit.gmm.priors[i] - count / n as f64).abs())
            .max((&fit.gmm.mu[i][1] - &mean).amax())
            .max(relative_error(&fit.gmm.sigma[i][1], &cov));
        // And the y block against the truth, within four standard errors.
        let (mu, sigma) = (&fit.gmm.mu[i][1], &fit.gmm.sigma[i][1]);
        let s = &seg_sigma[seg];
        for a in 0..2 {
            let err = (mu[1 + a] - seg_mu[seg][a]).abs();
            let se = (s[(a, a)] / count).sqrt();
            assert!(
                err < 4.0 * se,
                "segment {seg} mean[{a}]: off by {err:.2e}, se {se:.2e}"
            );
            for b in 0..2 {
                let err = (sigma[(1 + a, 1 + b)] - s[(a, b)]).abs();
                let se = ((s[(a, a)] * s[(b, b)] + s[(a, b)].powi(2)) / count).sqrt();
                assert!(
                    err < 4.0 * se,
                    "segment {seg} sigma[{a},{b}]: off by {err:.2e}"
                );
            }
        }
        // The world frame sees the same samples spread along the circle: its y block is
        // thousands of times less precise than the moving frame's.
        let world_det = fit.gmm.sigma[i][0].view((1, 1), (2, 2)).determinant();
        let local_det = sigma.view((1, 1), (2, 2)).determinant();
        println!("segment {seg}: |Sigma_y| world {world_det:.2e}, moving frame {local_det:.2e}");
        assert!(world_det > 1e3 * local_det);
    }
    println!("max difference from the labelled moments in the moving frame: {oracle_err:.2e}");
    assert!(
        oracle_err < 1e-9,
        "EM is {oracle_err:.2e} from the labelled moments"
    );
}

#[test]
fn em_gives_the_same_mixture_far_from_the_origin() {
    // One-pass moments lose digits to cancellation when the data sit far from where they are
    // taken: the mixture moved 1e6 away (1e7 standard deviations) must fit the same.
    let (x, _) = sample_mixture(11);
    let offset = DVector::from_column_slice(&[0.0, 1e6, -1e6]);
    let mut far = x.clone();
    for mut c in far.column_iter_mut() {
        c += &offset;
    }
    // The same EM from the same k-means start, on each copy of the data.
    let (fit_near, fit_far) = (
        fit_from_kmeans(&one_frame_data(x)),
        fit_from_kmeans(&one_frame_data(far)),
    );
    let (_, true_mu, _) = truth();
    let near = match_components(&fit_near.gmm, 0, &true_mu);
    let shifted: Vec<DVector<f64>> = true_mu.iter().map(|m| m + &offset).collect();
    let far_match = match_components(&fit_far.gmm, 0, &shifted);
    let (mut mean_err, mut cov_err, mut prior_err) = (0.0f64, 0.0f64, 0.0f64);
    for (&a, &b) in near.iter().zip(&far_match) {
        prior_err = prior_err.max((fit_near.gmm.priors[a] - fit_far.gmm.priors[b]).abs());
        mean_err = mean_err.max((&fit_near.gmm.mu[a][0] + &offset - &fit_far.gmm.mu[b][0]).amax());
        cov_err = cov_err.max(relative_error(
            &fit_far.gmm.sigma[b][0],
            &fit_near.gmm.sigma[a][0],
        ));
    }
    println!(
        "1e6 away: priors differ by {prior_err:.1e}, means by {mean_err:.1e}, \
         covariances by {cov_err:.1e} (relative)"
    );
    // Shifting the data by 1e6 rounds each coordinate by up to 1e6 eps = 1e-10, 1e-9 of a
    // standard deviation: measured, the covariances move by 3e-11 of their size.
    assert!(prior_err < 1e-9);
    assert!(mean_err < 1e-8);
    assert!(cov_err < 1e-8);
}

#[test]
fn reported_log_likelihood_is_one_iteration_old_as_pbdlibs() {
    // history[n] is the E-step of iteration n + 1, which scores the parameters after n M-steps;
    // so the log-likelihood a fit reports is that of the model one M-step before the one it
    // returns. Checked against fits stopped 1, 2, ... iterations earlier (tol = -inf stops
    // exactly at max_iter - 1).
    // The reaching task's demos: overlapping components, so each iteration still gains.
    let task = ReachTask {
        dim: 2,
        demos: 4,
        ..ReachTask::default()
    };
    let k = 4;
    let data = prepare(&reach_demos(&task), &TrainingSettings::with_components(k))
        .unwrap()
        .data;
    let init = init_time_based(&data, k, 1e-4).unwrap();
    let run = |iterations: usize| {
        let params = EmParams {
            reg: 1e-8,
            tol: f64::NEG_INFINITY,
            min_iter: 1,
            max_iter: iterations + 1,
        };
        let fit = fit(&data, init.clone(), &params, |_| ControlFlow::Continue(())).unwrap();
        assert_eq!(fit.iterations, iterations);
        fit
    };
    let mut log_gamma = DMatrix::zeros(k, data.samples());
    let mut score = |gmm: &TpGmm| e_step(&data, gmm, &mut log_gamma, 0).unwrap();
    let longest = run(8);
    assert_eq!(
        longest.history[0],
        score(&init),
        "history[0] scores the initial model"
    );
    for m in 2..8 {
        assert_eq!(
            longest.history[m],
            score(&run(m).gmm),
            "history[{m}] scores the model after {m} M-steps"
        );
    }
    let returned = score(&longest.gmm);
    println!(
        "reported {:.9}, the returned model scores {returned:.9}",
        longest.log_likelihood
    );
    assert_eq!(
        longest.log_likelihood,
        score(&run(7).gmm),
        "the reported log-likelihood is not that of the model one M-step earlier"
    );
    assert!(
        returned - longest.log_likelihood > 1e-9,
        "the returned model scores {returned}, the report {}: it should be one M-step behind",
        longest.log_likelihood
    );
}

#[test]
fn log_responsibilities_are_the_e_steps_even_after_the_m_step() {
    // The M-step reuses the workspace's gamma as its per-component weights; the
    // log-responsibilities must still be the E-step's, normalised over components per sample,
    // and equal the definition computed here with nalgebra alone.
    let (x, _) = sample_mixture(7);
    let data = one_frame_data(x.clone());
    let gmm = init_time_based(&data, 3, 1e-4).unwrap();
    let mut ws = EmWorkspace::new(&data, 3);
    ws.e_step(&gmm, 1).unwrap();
    let mut before = DMatrix::zeros(3, SAMPLES);
    ws.log_responsibilities(&mut before);
    let mut next = gmm.clone();
    assert_eq!(ws.m_step(1e-8, &mut next), 0);
    let mut after = DMatrix::zeros(3, SAMPLES);
    ws.log_responsibilities(&mut after);
    assert_eq!(before, after, "the M-step changed the log-responsibilities");
    let (mut worst_norm, mut worst_def) = (0.0f64, 0.0f64);
    for n in 0..SAMPLES {
        let xn = x.column(n).into_owned();
        let joint: Vec<f64> = (0..3)
            .map(|i| gmm.priors[i].ln() + log_pdf(&xn, &gmm.mu[i][0], &gmm.sigma[i][0]))
            .collect();
        let m = joint.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = m + joint.iter().map(|l| (l - m).exp()).sum::<f64>().ln();
        let total: f64 = (0..3).map(|i| after[(i, n)].exp()).sum();
        worst_norm = worst_norm.max((total - 1.0).abs());
        for i in 0..3 {
            // Compared where gamma is not negligible: tiny gammas carry the log's absolute error.
            if joint[i] - lse > -30.0 {
                worst_def = worst_def.max((after[(i, n)] - (joint[i] - lse)).abs());
            }
        }
    }
    println!("sum_i gamma_ni - 1: {worst_norm:.1e}; log gamma vs its definition: {worst_def:.1e}");
    assert!(
        worst_norm < 1e-12,
        "gamma sums to 1 + {worst_norm} over components"
    );
    assert!(
        worst_def < 1e-9,
        "log gamma is {worst_def} from its definition"
    );
}

#[test]
fn a_collapsed_component_is_reseeded_onto_the_outlier_cluster_no_component_covers() {
    // The three-component mixture plus an outlier cluster of 40 samples some 60 standard
    // deviations from every component. The start has the three true components (k-means on the
    // clean data) and a fourth at y = (-50, -50), where no sample is: in the first E-step its
    // summed responsibility underflows to 0 (every sample is explained better by more than
    // e^708). EM re-seeds it at the worst-explained sample, an outlier, and it ends on the
    // outlier cluster while the others keep the labelled moments.
    const OUTLIERS: usize = 40;
    let (clean, labels) = sample_mixture(11);
    let mut rng = Rng::seed(4);
    let outlier_mean = DVector::from_column_slice(&[0.5, 8.0, 8.0]);
    let outlier_chol = DMatrix::from_diagonal(&DVector::from_column_slice(&[0.05, 0.05, 0.05]));
    let n = SAMPLES + OUTLIERS;
    let mut x = DMatrix::zeros(3, n);
    x.columns_mut(0, SAMPLES).copy_from(&clean);
    for c in SAMPLES..n {
        x.set_column(c, &sample_gaussian(&mut rng, &outlier_mean, &outlier_chol));
    }
    let mut init = init_kmeans(&one_frame_data(clean), 3, 1e-4, 3).unwrap();
    init.priors = vec![0.2, 0.2, 0.2, 0.4];
    init.mu
        .push(vec![DVector::from_column_slice(&[0.5, -50.0, -50.0])]);
    init.sigma.push(vec![DMatrix::identity(3, 3) * 1e-2]);
    let data = one_frame_data(x.clone());
    let fit = fit(&data, init, &EM_PARAMS, |_| ControlFlow::Continue(())).unwrap();
    println!(
        "re-seeded {} component(s); {} iterations, history {:?}",
        fit.reseeded, fit.iterations, fit.history
    );
    assert_stopping_rule(&fit, &EM_PARAMS);
    // EM is monotone but for the re-seed, which may cost up to ln(1 + 1/N) once.
    for w in fit.history.windows(2) {
        assert!(w[1] >= w[0] - (1.0 + 1.0 / n as f64).ln() - 1e-12, "{w:?}");
    }
    let prior_sum: f64 = fit.gmm.priors.iter().sum();
    assert!((prior_sum - 1.0).abs() < 1e-12, "priors sum to {prior_sum}");

    let (_, true_mu, _) = truth();
    let mut all_mu = true_mu.clone();
    all_mu.push(outlier_mean.clone());
    let matching = match_components(&fit.gmm, 0, &all_mu);
    let mut oracle_err = 0.0f64;
    for (t, &i) in matching.iter().enumerate() {
        let cols: Vec<usize> = if t < 3 {
            (0..SAMPLES).filter(|&c| labels[c] == t).collect()
        } else {
            (SAMPLES..n).collect()
        };
        let (mean, cov) = sample_moments(&x, &cols);
        let cov = cov + DMatrix::identity(3, 3) * EM_PARAMS.reg;
        oracle_err = oracle_err
            .max((fit.gmm.priors[i] - cols.len() as f64 / n as f64).abs())
            .max((&fit.gmm.mu[i][0] - mean).amax())
            .max(relative_error(&fit.gmm.sigma[i][0], &cov));
    }
    println!(
        "max difference from the labelled moments (outliers as a fourth label): {oracle_err:.2e}"
    );
    assert!(
        oracle_err < 1e-9,
        "EM is {oracle_err:.2e} from the labelled moments"
    );
    assert_eq!(fit.reseeded, 1, "one collapse, at the first M-step");
}
