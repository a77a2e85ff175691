//! Gaussian mixture regression (eq. 2) for any split of input and output dimensions, with
//! both covariance forms. The conditioning constants are computed once per set of Gaussians
//! ([`Gmr::set_components`]); [`Gmr::predict`] is then cheap and allocation-free.

use nalgebra::{DMatrix, DVector};

use crate::gmm::LN_2PI;
use crate::linalg::{
    add_scaled, add_to_diagonal, cholesky_in_place, cholesky_solve_in_place, log_det_from_cholesky,
    log_sum_exp, mahalanobis_sq, symmetrize, NotPositiveDefinite,
};

/// How the covariance of the GMR estimate is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CovarianceForm {
    /// `sum_i h_i (S_i + m_i m_i^T) - y y^T`: the covariance of the mixture (pbdlib's).
    #[default]
    MomentMatched,
    /// The paper's `sum_i h_i^2 S_i`: the covariance of a weighted sum of independent estimates.
    Paper,
}

/// GMR over K Gaussians, conditioning the dimensions `output` on the dimensions `input`.
#[derive(Debug, Clone)]
pub struct Gmr {
    input: Vec<usize>,
    output: Vec<usize>,
    log_priors: Vec<f64>,
    priors_seen: Vec<f64>,
    mu_in: Vec<DVector<f64>>,
    mu_out: Vec<DVector<f64>>,
    chol_in: Vec<DMatrix<f64>>,
    log_norm: Vec<f64>,
    /// `Sigma^OI (Sigma^I)^-1`.
    gain: Vec<DMatrix<f64>>,
    /// `S_i = Sigma^O - Sigma^OI (Sigma^I)^-1 Sigma^IO`.
    cond_cov: Vec<DMatrix<f64>>,
    // Per-prediction state and scratch.
    log_h: Vec<f64>,
    h: Vec<f64>,
    m: Vec<DVector<f64>>,
    diff: DVector<f64>,
    work: Vec<f64>,
    column: Vec<f64>,
}

impl Gmr {
    /// Buffers for `k` Gaussians; `input` and `output` index the dimensions of their means.
    pub fn new(k: usize, input: &[usize], output: &[usize]) -> Self {
        let (ni, no) = (input.len(), output.len());
        Gmr {
            input: input.to_vec(),
            output: output.to_vec(),
            log_priors: vec![0.0; k],
            priors_seen: vec![f64::NAN; k],
            mu_in: vec![DVector::zeros(ni); k],
            mu_out: vec![DVector::zeros(no); k],
            chol_in: vec![DMatrix::zeros(ni, ni); k],
            log_norm: vec![0.0; k],
            gain: vec![DMatrix::zeros(no, ni); k],
            cond_cov: vec![DMatrix::zeros(no, no); k],
            log_h: vec![0.0; k],
            h: vec![0.0; k],
            m: vec![DVector::zeros(no); k],
            diff: DVector::zeros(ni),
            work: vec![0.0; ni],
            column: vec![0.0; ni],
        }
    }

    /// GMR conditioning the last dimensions on the first `input_dim` of `dim`.
    pub fn with_leading_input(k: usize, input_dim: usize, dim: usize) -> Self {
        let input: Vec<usize> = (0..input_dim).collect();
        let output: Vec<usize> = (input_dim..dim).collect();
        Gmr::new(k, &input, &output)
    }

    /// Precomputes, for each Gaussian, `(Sigma^I)^-1` (as a Cholesky factor), the regression
    /// gain and the conditional covariance `S_i`. Allocation-free.
    pub fn set_components(
        &mut self,
        priors: &[f64],
        mu: &[DVector<f64>],
        sigma: &[DMatrix<f64>],
    ) -> Result<(), (usize, NotPositiveDefinite)> {
        let ni = self.input.len();
        for i in 0..priors.len() {
            // The log is taken only when a prior changes: set_components runs at every frame update.
            if self.priors_seen[i] != priors[i] {
                self.priors_seen[i] = priors[i];
                self.log_priors[i] = priors[i].ln();
            }
            for (a, &r) in self.input.iter().enumerate() {
                self.mu_in[i][a] = mu[i][r];
                for (b, &c) in self.input.iter().enumerate() {
                    self.chol_in[i][(a, b)] = sigma[i][(r, c)];
                }
            }
            for (a, &r) in self.output.iter().enumerate() {
                self.mu_out[i][a] = mu[i][r];
            }
            cholesky_in_place(&mut self.chol_in[i]).map_err(|e| (i, e))?;
            self.log_norm[i] =
                -0.5 * (log_det_from_cholesky(&self.chol_in[i]) + ni as f64 * LN_2PI);
            // gain row a = (Sigma^I)^-1 Sigma^{I,o_a}, as Sigma^I is symmetric.
            for (a, &ro) in self.output.iter().enumerate() {
                for (b, &ri) in self.input.iter().enumerate() {
                    self.column[b] = sigma[i][(ri, ro)];
                }
                cholesky_solve_in_place(&self.chol_in[i], &mut self.column);
                for b in 0..ni {
                    self.gain[i][(a, b)] = self.column[b];
                }
            }
            for (a, &ra) in self.output.iter().enumerate() {
                for (b, &rb) in self.output.iter().enumerate() {
                    let mut s = sigma[i][(ra, rb)];
                    for (c, &rc) in self.input.iter().enumerate() {
                        s -= self.gain[i][(a, c)] * sigma[i][(rc, rb)];
                    }
                    self.cond_cov[i][(a, b)] = s;
                }
            }
            symmetrize(&mut self.cond_cov[i]);
        }
        Ok(())
    }

    /// Eq. (2) at input `u`: activations `h_i ∝ pi_i N(u | mu_i^I, Sigma_i^I)` (normalised in
    /// log space), `m_i = mu_i^O + Sigma_i^OI (Sigma_i^I)^-1 (u - mu_i^I)`, `y = sum_i h_i m_i`,
    /// and its covariance in the chosen form, plus `reg I`.
    // Index loops: `diff`, `u` and `mu_in[i]` are read at the same input coordinate `a`.
    #[allow(clippy::needless_range_loop)]
    pub fn predict(
        &mut self,
        u: &[f64],
        form: CovarianceForm,
        reg: f64,
        mean: &mut DVector<f64>,
        cov: &mut DMatrix<f64>,
    ) {
        let k = self.log_priors.len();
        self.update_activations(u);
        for i in 0..k {
            for a in 0..self.input.len() {
                self.diff[a] = u[a] - self.mu_in[i][a];
            }
            self.m[i].copy_from(&self.mu_out[i]);
            self.m[i].gemv(1.0, &self.gain[i], &self.diff, 1.0);
        }
        mean.fill(0.0);
        cov.fill(0.0);
        for i in 0..k {
            let h = self.h[i];
            mean.axpy(h, &self.m[i], 1.0);
            match form {
                CovarianceForm::MomentMatched => {
                    add_scaled(cov, &self.cond_cov[i], h);
                    cov.ger(h, &self.m[i], &self.m[i], 1.0);
                }
                CovarianceForm::Paper => add_scaled(cov, &self.cond_cov[i], h * h),
            }
        }
        if form == CovarianceForm::MomentMatched {
            cov.ger(-1.0, mean, mean, 1.0);
        }
        add_to_diagonal(cov, reg);
        symmetrize(cov);
    }

    /// The activations `h_i(u)` alone (see [`Gmr::predict`]), readable with [`Gmr::activations`].
    // Index loops: `diff`, `u` and `mu_in[i]` are read at the same input coordinate `a`.
    #[allow(clippy::needless_range_loop)]
    pub fn update_activations(&mut self, u: &[f64]) {
        let k = self.log_priors.len();
        for i in 0..k {
            for a in 0..self.input.len() {
                self.diff[a] = u[a] - self.mu_in[i][a];
            }
            self.log_h[i] = self.log_priors[i] + self.log_norm[i]
                - 0.5 * mahalanobis_sq(&self.chol_in[i], self.diff.as_slice(), &mut self.work);
        }
        let lse = log_sum_exp(&self.log_h);
        for i in 0..k {
            self.h[i] = (self.log_h[i] - lse).exp();
        }
    }

    /// Activations `h_i` of the last [`Gmr::predict`] or [`Gmr::update_activations`].
    pub fn activations(&self) -> &[f64] {
        &self.h
    }

    /// Conditional covariances `S_i` of the current Gaussians.
    pub fn conditional_covariances(&self) -> &[DMatrix<f64>] {
        &self.cond_cov
    }
}
