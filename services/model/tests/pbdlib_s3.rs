//! Conformance with pbdlib-matlab's `demo_Riemannian_S3_GMR02` on its own data
//! (`../shared/data/pbdlib/s3gmr02.*`, GPLv3, read in place, never copied): GMR from time to a
//! unit quaternion, EM on the manifold with Gauss–Newton means (docs/method.md, item 12),
//! configured as that demo is (its init base, exactly 10 EM iterations and 10 Gauss–Newton
//! steps, reg 1e-4, its GMR covariance). pbdlib writes quaternions `w, x, y, z`; ours are
//! `x, y, z, w`.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector};
use serde_json::Value;
use skillspring_model::demos::TrainingData;
use skillspring_model::em::EmParams;
use skillspring_model::gmm::TpGmm;
use skillspring_model::orientation::{
    fit, init_kbins, ManifoldGaussian, ManifoldGmr, OrientedData, Recipe,
};
use skillspring_test_support::pbdlib_dir_with;

/// The bound; the differences are rounding, about 1e-13 here.
const TOL: f64 = 1e-6;

fn read(path: PathBuf) -> Value {
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn xyzw(wxyz: &Value) -> [f64; 4] {
    [f(&wxyz[1]), f(&wxyz[2]), f(&wxyz[3]), f(&wxyz[0])]
}

/// `|a − b|` of quaternions, up to q ↔ −q.
fn quat_diff(a: [f64; 4], b: [f64; 4]) -> f64 {
    let d = |s: f64| (0..4).map(|i| (a[i] - s * b[i]).abs()).fold(0.0, f64::max);
    d(1.0).min(d(-1.0))
}

fn matrix_diff(ours: &DMatrix<f64>, theirs: &Value) -> f64 {
    let mut worst: f64 = 0.0;
    for r in 0..ours.nrows() {
        for c in 0..ours.ncols() {
            worst = worst.max((ours[(r, c)] - f(&theirs[r][c])).abs());
        }
    }
    worst
}

/// The demos as training data: input t, no position, the orientation in one identity frame.
fn oriented_data(dir: &Path) -> (TrainingData, Vec<Vec<[f64; 4]>>) {
    let data = read(dir.join("s3gmr02.data.json"));
    let (mut t, mut q, mut lengths) = (Vec::new(), Vec::new(), Vec::new());
    for demo in data["demos"].as_array().unwrap() {
        let ts = demo["t"].as_array().unwrap();
        lengths.push(ts.len());
        t.extend(ts.iter().map(f));
        q.extend(demo["q_wxyz"].as_array().unwrap().iter().map(xyzw));
    }
    let data = TrainingData {
        input_dim: 1,
        out_dim: 0,
        local: vec![DMatrix::from_row_slice(1, t.len(), &t)],
        demo_lengths: lengths,
    };
    (data, vec![q])
}

/// The largest difference of `gmm` from pbdlib's `{priors, mu_man, sigma}` in `expected`.
fn model_diff(gmm: &TpGmm, expected: &Value) -> f64 {
    let mu_q = gmm.mu_q.as_ref().unwrap();
    let mut worst: f64 = 0.0;
    for i in 0..gmm.components() {
        let man = &expected["mu_man"][i];
        worst = worst
            .max((gmm.priors[i] - f(&expected["priors"][i])).abs())
            .max((gmm.mu[i][0][0] - f(&man[0])).abs())
            .max(quat_diff(
                mu_q[i][0],
                [f(&man[2]), f(&man[3]), f(&man[4]), f(&man[1])],
            ))
            .max(matrix_diff(&gmm.sigma[i][0], &expected["sigma"][i]));
    }
    worst
}

#[test]
fn s3_gmr02_model_and_path_match_pbdlib() {
    let Some(dir) = pbdlib_dir_with(&["s3gmr02.data.json", "s3gmr02.expected.json"]) else {
        return;
    };
    let expected = read(dir.join("s3gmr02.expected.json"));
    let (euclidean, q) = oriented_data(&dir);
    let data = OrientedData {
        data: &euclidean,
        q: &q,
    };
    let k = expected["config"]["nbStates"].as_u64().unwrap() as usize;
    let reg = f(&expected["config"]["params_diagRegFact"]);

    // pbdlib's init base (w, x, y, z) = (0, 1, 0, 0).
    let init = init_kbins(&data, k, [1.0, 0.0, 0.0, 0.0], reg).unwrap();
    let init_diff = model_diff(&init, &expected["init"]);
    println!("kbins init: max |ours - pbdlib| = {init_diff:.2e}");
    assert!(init_diff < TOL, "init differs by {init_diff}");

    let params = EmParams {
        reg,
        tol: f64::NEG_INFINITY,
        min_iter: 10,
        max_iter: 10,
    };
    let mut trace = Vec::new();
    let fit = fit(&data, init, &params, &Recipe::PBDLIB, |p| {
        trace.push(p.log_likelihood);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(fit.iterations, 10);
    let ll_diff = trace
        .iter()
        .zip(expected["em_log_likelihood"].as_array().unwrap())
        .map(|(a, b)| (a - f(b)).abs())
        .fold(0.0, f64::max);
    println!("EM log-likelihoods (10): max |ours - pbdlib| = {ll_diff:.2e}");
    assert!(ll_diff < TOL, "log-likelihoods differ by {ll_diff}");
    let model_diff = model_diff(&fit.gmm, &expected);
    println!("model after EM: max |ours - pbdlib| = {model_diff:.2e}");
    assert!(model_diff < TOL, "model differs by {model_diff}");

    let gmm = &fit.gmm;
    let mut gmr = ManifoldGmr::new(k, 1, 0);
    for i in 0..k {
        let gaussian = ManifoldGaussian {
            mean: DVector::from_element(1, gmm.mu[i][0][0]),
            q: gmm.mu_q.as_ref().unwrap()[i][0],
            sigma: gmm.sigma[i][0].clone(),
        };
        gmr.set_component(i, gmm.priors[i], &gaussian).unwrap();
    }
    let g = &expected["gmr"];
    let (mut q_diff, mut cov_diff, mut h_diff) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (n, t) in g["t"].as_array().unwrap().iter().enumerate() {
        gmr.predict(&[f(t)], &Recipe::PBDLIB, 0.0);
        q_diff = q_diff.max(quat_diff(gmr.orientation(), xyzw(&g["q_wxyz"][n])));
        cov_diff = cov_diff.max(matrix_diff(gmr.covariance(), &g["cov"][n]));
        for (i, h) in gmr.activations().iter().enumerate() {
            h_diff = h_diff.max((h - f(&g["h"][n][i])).abs());
        }
    }
    println!(
        "GMR at the 50 demo times: max |ours - pbdlib|: q {q_diff:.2e}, cov {cov_diff:.2e}, h {h_diff:.2e}"
    );
    assert!(q_diff < TOL && cov_diff < TOL && h_diff < TOL);
}
