//! Helpers shared by the integration tests: Gaussian sampling, random rotations and covariances,
//! all driven by the crate's seeded generator so that every run sees the same numbers.

#![allow(dead_code)]

use nalgebra::{DMatrix, DVector};
use skillspring_model::gmm::TpGmm;
use skillspring_model::rng::Rng;

/// A draw of `N(mu, L L^T)` given the lower Cholesky factor `l`.
pub fn sample_gaussian(rng: &mut Rng, mu: &DVector<f64>, l: &DMatrix<f64>) -> DVector<f64> {
    let z = DVector::from_fn(mu.len(), |_, _| rng.normal());
    mu + l * z
}

/// A random orthogonal n x n matrix (QR of a Gaussian matrix, signs fixed so it is uniform);
/// with `reflect` its determinant is -1, otherwise +1.
pub fn random_orthogonal(rng: &mut Rng, n: usize, reflect: bool) -> DMatrix<f64> {
    let g = DMatrix::from_fn(n, n, |_, _| rng.normal());
    let qr = g.qr();
    let (mut q, r) = (qr.q(), qr.r());
    for c in 0..n {
        if r[(c, c)] < 0.0 {
            q.column_mut(c).neg_mut();
        }
    }
    let det = q.determinant();
    if (det < 0.0) != reflect {
        q.column_mut(0).neg_mut();
    }
    q
}

/// `Q diag(eigenvalues) Q^T` for a random rotation Q: an SPD matrix with a known spectrum.
pub fn spd_with_eigenvalues(rng: &mut Rng, eigenvalues: &[f64]) -> DMatrix<f64> {
    let q = random_orthogonal(rng, eigenvalues.len(), false);
    let m = &q * DMatrix::from_diagonal(&DVector::from_column_slice(eigenvalues)) * q.transpose();
    (&m + m.transpose()) * 0.5
}

/// `log N(x | mu, sigma)` computed with nalgebra alone, independently of the crate's linalg.
pub fn log_pdf(x: &DVector<f64>, mu: &DVector<f64>, sigma: &DMatrix<f64>) -> f64 {
    let chol = sigma.clone().cholesky().expect("SPD covariance");
    let diff = x - mu;
    let z = chol.l().solve_lower_triangular(&diff).expect("invertible");
    let log_det = 2.0 * chol.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    -0.5 * (z.norm_squared() + log_det + x.len() as f64 * (2.0 * std::f64::consts::PI).ln())
}

/// Sample mean and maximum-likelihood covariance (divided by N) of the columns `cols` of `x`.
pub fn sample_moments(x: &DMatrix<f64>, cols: &[usize]) -> (DVector<f64>, DMatrix<f64>) {
    let n = cols.len() as f64;
    let mut mean = DVector::zeros(x.nrows());
    for &c in cols {
        mean += x.column(c);
    }
    mean /= n;
    let mut cov = DMatrix::zeros(x.nrows(), x.nrows());
    for &c in cols {
        let d = x.column(c) - &mean;
        cov += &d * d.transpose();
    }
    (mean, cov / n)
}

/// Largest absolute entry of `a - b` divided by the largest absolute entry of `b`.
pub fn relative_error(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).amax() / b.amax()
}

/// A TP-GMM over `xi = [t; y]` (U = 1) from its components `(weight, mu_i, sigma_i)`, one local
/// Gaussian per frame in `mu_i` and `sigma_i`; the priors are the weights over their sum.
pub fn tp_gmm(
    components: impl IntoIterator<Item = (f64, Vec<DVector<f64>>, Vec<DMatrix<f64>>)>,
) -> TpGmm {
    let (weights, (mu, sigma)): (Vec<f64>, (Vec<_>, Vec<_>)) = components
        .into_iter()
        .map(|(weight, mu, sigma)| (weight, (mu, sigma)))
        .unzip();
    let total: f64 = weights.iter().sum();
    TpGmm {
        mu_q: None,
        priors: weights.iter().map(|w| w / total).collect(),
        mu,
        sigma,
        input_dim: 1,
    }
}

/// The synthetic reach of the smoothing and stiffness tests: 2-D, start, goal and a distractor
/// frame, 6 demos of 2 s at 100 Hz (seed 1).
pub fn reach_task_2d() -> skillspring_model::synthetic::ReachTask {
    skillspring_model::synthetic::ReachTask {
        dim: 2,
        demos: 6,
        samples: 200,
        dt: 0.01,
        distractor: true,
        seed: 1,
    }
}

/// [`reach_task_2d`]'s demos as a sensor gives them: positions only (dx, ddx derived from x),
/// with `noise` m of Gaussian noise (seeded) on every coordinate.
pub fn reach_positions_2d(noise: f64) -> skillspring_proto::DemosFile {
    let mut file = skillspring_model::synthetic::reach_demos(&reach_task_2d());
    let mut rng = Rng::seed(42);
    for demo in &mut file.demos {
        demo.dx = None;
        demo.ddx = None;
        for row in &mut demo.x {
            for v in row.iter_mut() {
                *v += noise * rng.normal();
            }
        }
    }
    file
}
