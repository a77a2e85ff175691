//! GMR (eq. 2) from the input to (position attractor, orientation) on R^D × S³
//! (docs/method.md, item 12). The conditioning constants are computed once per set of
//! Gaussians; [`ManifoldGmr::predict`] iterates in the tangent space of its estimate, each
//! component's output block transported there. Allocation-free after `new`.

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::product::{transport_block, ManifoldGaussian};
use super::{mat3_vec, norm3, Recipe};
use crate::gmm::LN_2PI;
use crate::linalg::{
    cholesky_in_place, cholesky_solve_in_place, log_det_from_cholesky, log_sum_exp, mahalanobis_sq,
    NotPositiveDefinite,
};

/// How an estimate's iteration ended: the steps it took and the size of its last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManifoldPrediction {
    pub steps: usize,
    pub residual: f64,
}

/// GMR over K Gaussians on `[u; y; orientation]`, conditioning `(y, orientation)` on u.
#[derive(Debug, Clone)]
pub struct ManifoldGmr {
    input_dim: usize,
    out_dim: usize,
    log_priors: Vec<f64>,
    mu_in: Vec<DVector<f64>>,
    mu_y: Vec<DVector<f64>>,
    mu_q: Vec<[f64; 4]>,
    chol_in: Vec<DMatrix<f64>>,
    log_norm: Vec<f64>,
    /// `Σ^OI (Σ^I)⁻¹`, at the component's own mean.
    gain: Vec<DMatrix<f64>>,
    /// `Σ^O − Σ^OI (Σ^I)⁻¹ Σ^IO`, at the component's own mean.
    cond: Vec<DMatrix<f64>>,
    // Per-prediction state and scratch.
    started: bool,
    h: Vec<f64>,
    log_h: Vec<f64>,
    ac: Vec<[f64; 9]>,
    offsets: Vec<DVector<f64>>,
    y: DVector<f64>,
    q: [f64; 4],
    cov: DMatrix<f64>,
    transported: DMatrix<f64>,
    step: DVector<f64>,
    diff: DVector<f64>,
    g: DVector<f64>,
    s: DMatrix<f64>,
    work: Vec<f64>,
}

impl ManifoldGmr {
    /// Buffers for `k` Gaussians with `input_dim` inputs and `out_dim` position outputs.
    pub fn new(k: usize, input_dim: usize, out_dim: usize) -> Self {
        let o = out_dim + 3;
        ManifoldGmr {
            input_dim,
            out_dim,
            log_priors: vec![0.0; k],
            mu_in: vec![DVector::zeros(input_dim); k],
            mu_y: vec![DVector::zeros(out_dim); k],
            mu_q: vec![quat::IDENTITY; k],
            chol_in: vec![DMatrix::zeros(input_dim, input_dim); k],
            log_norm: vec![0.0; k],
            gain: vec![DMatrix::zeros(o, input_dim); k],
            cond: vec![DMatrix::zeros(o, o); k],
            started: false,
            h: vec![0.0; k],
            log_h: vec![0.0; k],
            ac: vec![[0.0; 9]; k],
            offsets: vec![DVector::zeros(o); k],
            y: DVector::zeros(out_dim),
            q: quat::IDENTITY,
            cov: DMatrix::zeros(o, o),
            transported: DMatrix::zeros(o, o),
            step: DVector::zeros(o),
            diff: DVector::zeros(input_dim),
            g: DVector::zeros(o),
            s: DMatrix::zeros(input_dim, input_dim),
            work: vec![0.0; input_dim.max(o)],
        }
    }

    /// Sets component `i` from its (world) Gaussian over `[u; y; orientation]`.
    pub fn set_component(
        &mut self,
        i: usize,
        prior: f64,
        gaussian: &ManifoldGaussian,
    ) -> Result<(), NotPositiveDefinite> {
        let ManifoldGaussian { mean, q, sigma } = gaussian;
        let q = *q;
        let (u, o) = (self.input_dim, self.out_dim + 3);
        self.log_priors[i] = prior.ln();
        self.mu_in[i].copy_from(&mean.rows(0, u));
        self.mu_y[i].copy_from(&mean.rows(u, self.out_dim));
        self.mu_q[i] = q;
        self.s.copy_from(&sigma.view((0, 0), (u, u)));
        cholesky_in_place(&mut self.s)?;
        self.chol_in[i].copy_from(&self.s);
        self.log_norm[i] = -0.5 * (log_det_from_cholesky(&self.s) + u as f64 * LN_2PI);
        // gain = Σ^OI (Σ^I)⁻¹, row by row through the Cholesky factor.
        for r in 0..o {
            for c in 0..u {
                self.work[c] = sigma[(u + r, c)];
            }
            cholesky_solve_in_place(&self.s, &mut self.work[..u]);
            for c in 0..u {
                self.gain[i][(r, c)] = self.work[c];
            }
        }
        let cond = &mut self.cond[i];
        for r in 0..o {
            for c in 0..o {
                let through: f64 = (0..u)
                    .map(|k| self.gain[i][(r, k)] * sigma[(k, u + c)])
                    .sum();
                cond[(r, c)] = sigma[(u + r, u + c)] - through;
            }
        }
        Ok(())
    }

    /// The next [`ManifoldGmr::predict`] starts at the most active component, as at the
    /// first input of a reproduction.
    pub fn restart(&mut self) {
        self.started = false;
    }

    /// `h_i(input)`, summing to 1.
    fn activations_at(&mut self, input: &[f64]) {
        for i in 0..self.h.len() {
            for c in 0..self.input_dim {
                self.diff[c] = input[c] - self.mu_in[i][c];
            }
            let m = mahalanobis_sq(&self.chol_in[i], self.diff.as_slice(), &mut self.work);
            self.log_h[i] = self.log_priors[i] + self.log_norm[i] - 0.5 * m;
        }
        let lse = log_sum_exp(&self.log_h);
        for (h, l) in self.h.iter_mut().zip(&self.log_h) {
            *h = (l - lse).exp();
        }
    }

    /// Every component's offset `u_i` at the current estimate, and their weighted sum in `step`.
    fn offsets_at_estimate(&mut self, input: &[f64]) {
        let d = self.out_dim;
        self.step.fill(0.0);
        for i in 0..self.h.len() {
            for c in 0..self.input_dim {
                self.diff[c] = input[c] - self.mu_in[i][c];
            }
            self.g.gemv(1.0, &self.gain[i], &self.diff, 0.0);
            self.ac[i] = quat::transport(self.mu_q[i], self.q);
            let off = &mut self.offsets[i];
            for r in 0..d {
                off[r] = self.mu_y[i][r] - self.y[r] + self.g[r];
            }
            let turned = mat3_vec(&self.ac[i], [self.g[d], self.g[d + 1], self.g[d + 2]]);
            let l = quat::logmap(self.mu_q[i], self.q);
            for a in 0..3 {
                off[d + a] = l[a] + turned[a];
            }
            self.step.axpy(self.h[i], off, 1.0);
        }
    }

    /// The estimate at `input`: [`ManifoldGmr::attractor`], [`ManifoldGmr::orientation`] and
    /// [`ManifoldGmr::covariance`] (`reg` on its diagonal unless `recipe.pbdlib`).
    pub fn predict(&mut self, input: &[f64], recipe: &Recipe, reg: f64) -> ManifoldPrediction {
        let d = self.out_dim;
        self.activations_at(input);
        if !self.started {
            let best = (0..self.h.len())
                .max_by(|&a, &b| self.h[a].total_cmp(&self.h[b]))
                .unwrap_or(0);
            self.y.copy_from(&self.mu_y[best]);
            self.q = self.mu_q[best];
            self.started = true;
        }
        let mut result = ManifoldPrediction {
            steps: 0,
            residual: f64::INFINITY,
        };
        for step in 0..recipe.steps.max(1) {
            self.offsets_at_estimate(input);
            let dq = [self.step[d], self.step[d + 1], self.step[d + 2]];
            self.y.axpy(1.0, &self.step.rows(0, d), 1.0);
            self.q = quat::expmap(dq, self.q);
            result = ManifoldPrediction {
                steps: step + 1,
                residual: self.step.rows(0, d).norm().hypot(norm3(dq)),
            };
            if result.residual < recipe.tol {
                break;
            }
        }
        if !recipe.pbdlib {
            // Item 12: the moment match with the u_i at the final estimate.
            self.offsets_at_estimate(input);
        }
        self.moment_match(recipe, reg);
        result
    }

    /// `Σ h_i (B_i S_i B_iᵀ + u_i u_iᵀ) − û ûᵀ + reg I`, `B_i = blkdiag(I_D, Ac_i)`;
    /// pbdlib's demo without the last two terms.
    fn moment_match(&mut self, recipe: &Recipe, reg: f64) {
        let (d, o) = (self.out_dim, self.out_dim + 3);
        self.cov.fill(0.0);
        for i in 0..self.h.len() {
            self.transported.copy_from(&self.cond[i]);
            transport_block(&mut self.transported, &self.ac[i], d);
            let (h, off) = (self.h[i], &self.offsets[i]);
            self.cov.zip_apply(&self.transported, |a, b| *a += h * b);
            self.cov.ger(h, off, off, 1.0);
        }
        if !recipe.pbdlib {
            self.cov.ger(-1.0, &self.step, &self.step, 1.0);
            for r in 0..o {
                self.cov[(r, r)] += reg;
            }
        }
    }

    /// ŷ, the position attractor.
    pub fn attractor(&self) -> &DVector<f64> {
        &self.y
    }
    /// q̂, the orientation attractor.
    pub fn orientation(&self) -> [f64; 4] {
        self.q
    }
    /// The covariance of (ŷ, q̂), (D + 3)², the orientation block in the tangent space at q̂.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.cov
    }
    /// Component i's conditional covariance of (y, orientation) given the input, at its own
    /// mean, (D + 3)².
    pub fn conditional(&self, i: usize) -> &DMatrix<f64> {
        &self.cond[i]
    }
    /// h_i at the last input.
    pub fn activations(&self) -> &[f64] {
        &self.h
    }
}
