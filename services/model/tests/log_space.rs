//! The log-space E-step survives data where linear-space likelihoods underflow: 3 frames of
//! 7-D attractors (V = 8) with tight clusters and the transitions between them, where the
//! product over frames of every component's density is exactly 0.0 in f64, so a linear-space
//! E-step would divide 0 by 0.

mod common;

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use skillspring_model::demos::TrainingData;
use skillspring_model::em::{e_step, fit, EmParams};
use skillspring_model::gmm::TpGmm;
use skillspring_model::rng::Rng;

use common::{log_pdf, random_orthogonal, sample_moments, tp_gmm};

const D: usize = 7;
const V: usize = D + 1;
const K: usize = 3;
const P: usize = 3;
const CLUSTER: usize = 150;
const TRANSITION: usize = 60;
const REG: f64 = 1e-8;

/// The data in the world, the cluster of every sample (`None` for transition samples), and the
/// data seen from 3 frames (rotations, one a reflection, scaled by 0.5, 1 and 3).
fn data() -> (Vec<Option<usize>>, TrainingData) {
    let mut rng = Rng::seed(7);
    let centres: Vec<DVector<f64>> = (0..K)
        .map(|k| DVector::from_fn(D, |r, _| if r == k { 1.0 } else { 0.0 }))
        .collect();
    let spread = DVector::from_fn(D, |r, _| 0.015 + 0.002 * r as f64);
    let dt = 0.01;
    let mut world = Vec::new();
    let mut cluster = Vec::new();
    for k in 0..K {
        for _ in 0..CLUSTER {
            let y = &centres[k] + spread.component_mul(&DVector::from_fn(D, |_, _| rng.normal()));
            world.push(y);
            cluster.push(Some(k));
        }
        if k + 1 < K {
            // A straight, fast move to the next cluster, with the clusters' noise.
            for s in 0..TRANSITION {
                let r = (s + 1) as f64 / (TRANSITION + 1) as f64;
                let noise = spread.component_mul(&DVector::from_fn(D, |_, _| rng.normal()));
                world.push(&centres[k] * (1.0 - r) + &centres[k + 1] * r + noise);
                cluster.push(None);
            }
        }
    }
    let n = world.len();
    let frames: Vec<(DMatrix<f64>, DVector<f64>)> = [(0.5, false), (1.0, true), (3.0, false)]
        .iter()
        .map(|&(scale, reflect)| {
            let a = random_orthogonal(&mut rng, D, reflect) * scale;
            let b = DVector::from_fn(D, |_, _| rng.uniform() - 0.5);
            (a, b)
        })
        .collect();
    let local = frames
        .iter()
        .map(|(a, b)| {
            let a_inv = a.clone().try_inverse().unwrap();
            DMatrix::from_fn(V, n, |r, c| {
                if r == 0 {
                    (c + 1) as f64 * dt
                } else {
                    (&a_inv * (&world[c] - b))[r - 1]
                }
            })
        })
        .collect();
    (
        cluster,
        TrainingData {
            input_dim: 1,
            out_dim: D,
            local,
            demo_lengths: vec![n],
        },
    )
}

/// The model of the clusters alone: each cluster's moments in every frame (plus reg I), priors
/// by count. This is the model EM is in while it separates the clusters.
fn cluster_model(cluster: &[Option<usize>], data: &TrainingData) -> TpGmm {
    let n = data.samples();
    tp_gmm((0..K).map(|k| {
        let cols: Vec<usize> = (0..n).filter(|&c| cluster[c] == Some(k)).collect();
        let (mut mus, mut sigmas) = (vec![], vec![]);
        for x in &data.local {
            let (mean, cov) = sample_moments(x, &cols);
            mus.push(mean);
            sigmas.push(cov + DMatrix::identity(V, V) * REG);
        }
        (cols.len() as f64, mus, sigmas)
    }))
}

#[test]
fn log_space_e_step_survives_data_where_linear_space_likelihoods_underflow() {
    let (cluster, data) = data();
    let gmm = cluster_model(&cluster, &data);
    let n = data.samples();
    assert_eq!((data.frames(), data.dim()), (P, V));

    // The log-likelihoods `log pi_i + sum_j log N(X_nj | ...)`, computed with nalgebra alone.
    let mut expected_log = DMatrix::zeros(K, n);
    let mut underflow = Vec::new();
    let mut per_frame_representable = 0;
    for c in 0..n {
        let mut linear = 0.0;
        let mut frame_logs = [[0.0; P]; K];
        for i in 0..K {
            let mut product = gmm.priors[i];
            let mut lg = gmm.priors[i].ln();
            for (j, frame_log) in frame_logs[i].iter_mut().enumerate() {
                let x = data.local[j].column(c).into_owned();
                let l = log_pdf(&x, &gmm.mu[i][j], &gmm.sigma[i][j]);
                *frame_log = l;
                product *= l.exp();
                lg += l;
            }
            linear += product;
            expected_log[(i, c)] = lg;
        }
        if linear == 0.0 {
            underflow.push(c);
            let best = (0..K)
                .max_by(|&a, &b| expected_log[(a, c)].total_cmp(&expected_log[(b, c)]))
                .unwrap();
            per_frame_representable += frame_logs[best].iter().all(|l| l.exp() > 0.0) as usize;
        }
    }
    // The condition under test: at these samples sum_i pi_i prod_j N_ij is exactly 0.0, so a
    // linear-space E-step's responsibilities are 0/0.
    println!(
        "{} of {n} samples underflow in linear space; at {per_frame_representable} of them \
         the nearest component's density in every frame is itself > 0",
        underflow.len()
    );
    assert!(
        underflow.len() >= 40,
        "only {} samples underflow",
        underflow.len()
    );
    assert!(underflow.iter().all(|&c| cluster[c].is_none()));
    // At many of them no frame underflows alone for the nearest component: only the product
    // over the 3 frames does.
    assert!(per_frame_representable >= 20);
    let worst = underflow
        .iter()
        .map(|&c| {
            (0..K)
                .map(|i| expected_log[(i, c)])
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .fold(f64::INFINITY, f64::min);
    println!("lowest best-component log-likelihood among them: {worst:.1}");

    let mut log_gamma = DMatrix::zeros(K, n);
    let ll = e_step(&data, &gmm, &mut log_gamma, 1).unwrap();
    assert!(ll.is_finite());
    let mut worst_sum = 0.0f64;
    let mut worst_diff = 0.0f64;
    for c in 0..n {
        let col: Vec<f64> = (0..K).map(|i| log_gamma[(i, c)]).collect();
        assert!(
            col.iter().all(|v| v.is_finite() && *v <= 1e-12),
            "sample {c}: {col:?}"
        );
        let sum: f64 = col.iter().map(|v| v.exp()).sum();
        worst_sum = worst_sum.max((sum - 1.0).abs());
        // The same responsibilities from the nalgebra log-likelihoods (softmax after
        // subtracting the maximum).
        let max = (0..K)
            .map(|i| expected_log[(i, c)])
            .fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = (0..K).map(|i| (expected_log[(i, c)] - max).exp()).sum();
        for i in 0..K {
            let expected = (expected_log[(i, c)] - max).exp() / z;
            worst_diff = worst_diff.max((col[i].exp() - expected).abs());
        }
    }
    println!("|sum_i gamma - 1| <= {worst_sum:.1e}; |gamma - softmax| <= {worst_diff:.1e}");
    assert!(worst_sum < 1e-12);
    assert!(worst_diff < 1e-9);
    // The transition samples are not split evenly (what a `+realmin` linear E-step would give):
    // each goes to a neighbouring cluster almost surely.
    for &c in &underflow {
        let best = (0..K).map(|i| log_gamma[(i, c)].exp()).fold(0.0, f64::max);
        assert!(best > 0.99, "sample {c}: largest responsibility {best}");
    }

    // The full EM from this model runs through the underflowing samples to finite parameters.
    let params = EmParams {
        reg: REG,
        tol: 1e-5,
        min_iter: 5,
        max_iter: 100,
    };
    let fit = fit(&data, gmm, &params, |_| ControlFlow::Continue(())).unwrap();
    println!(
        "EM: {} iterations, history {:?}",
        fit.iterations, fit.history
    );
    assert!(fit.history.iter().all(|v| v.is_finite()));
    for w in fit.history.windows(2) {
        assert!(w[1] >= w[0] - 1e-9, "log-likelihood fell: {w:?}");
    }
    assert!((fit.gmm.priors.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    for i in 0..K {
        assert!(fit.gmm.priors[i] > 0.0 && fit.gmm.priors[i].is_finite());
        for j in 0..P {
            assert!(fit.gmm.mu[i][j].iter().all(|v| v.is_finite()));
            let s = &fit.gmm.sigma[i][j];
            assert!(s.iter().all(|v| v.is_finite()));
            assert!(s.clone().cholesky().is_some(), "sigma[{i}][{j}] is not SPD");
        }
    }
}
