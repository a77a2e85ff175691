//! The product of a component's Gaussians in its frames (eq. 3) on R^(U+D) × S³
//! (docs/method.md, item 12): iterative, in the tangent space of the current estimate, each
//! frame's covariance transported there. Allocation-free after [`Product::new`].

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::{norm3, Recipe};
use crate::gmm::TpGmm;
use crate::linalg::{
    cholesky_into, cholesky_solve_in_place, inverse_from_cholesky, symmetrize, NotPositiveDefinite,
};

/// A candidate frame's pose with its rotation as a quaternion (`q` is `q_A`).
#[derive(Debug, Clone, PartialEq)]
pub struct OrientedFrame {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub q: [f64; 4],
}

/// A Gaussian on R^E × S³: its Euclidean mean, its orientation mean, and its covariance
/// over `[e; orientation]` (E + 3), the orientation block in the tangent space at `q`.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifoldGaussian {
    pub mean: DVector<f64>,
    pub q: [f64; 4],
    pub sigma: DMatrix<f64>,
}

impl ManifoldGaussian {
    /// Zeros over E Euclidean dimensions, at the identity.
    pub fn zeros(e: usize) -> Self {
        ManifoldGaussian {
            mean: DVector::zeros(e),
            q: quat::IDENTITY,
            sigma: DMatrix::zeros(e + 3, e + 3),
        }
    }
}

/// How the iteration ended: the steps it took and the size of its last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProductResult {
    pub steps: usize,
    pub residual: f64,
}

/// `m ← B m Bᵀ` with `B = blkdiag(I_e, ac)`: a covariance transported on its orientation block.
pub(crate) fn transport_block(m: &mut DMatrix<f64>, ac: &[f64; 9], e: usize) {
    let v = m.nrows();
    for c in 0..v {
        let col = [m[(e, c)], m[(e + 1, c)], m[(e + 2, c)]];
        for a in 0..3 {
            m[(e + a, c)] = ac[3 * a] * col[0] + ac[3 * a + 1] * col[1] + ac[3 * a + 2] * col[2];
        }
    }
    for r in 0..v {
        let row = [m[(r, e)], m[(r, e + 1)], m[(r, e + 2)]];
        for a in 0..3 {
            m[(r, e + a)] = ac[3 * a] * row[0] + ac[3 * a + 1] * row[1] + ac[3 * a + 2] * row[2];
        }
    }
}

/// `m ← T m Tᵀ` with `T = blkdiag(I_offset, a, I)`: a covariance taken through a frame's `A`
/// (D x D) on the block that starts at `offset`. Allocation-free (`scratch` holds D values).
fn rotate_block(m: &mut DMatrix<f64>, a: &DMatrix<f64>, offset: usize, scratch: &mut [f64]) {
    let (v, d) = (m.nrows(), a.nrows());
    for c in 0..v {
        for r in 0..d {
            scratch[r] = (0..d).map(|k| a[(r, k)] * m[(offset + k, c)]).sum();
        }
        for r in 0..d {
            m[(offset + r, c)] = scratch[r];
        }
    }
    for r in 0..v {
        for c in 0..d {
            scratch[c] = (0..d).map(|k| m[(r, offset + k)] * a[(c, k)]).sum();
        }
        for c in 0..d {
            m[(r, offset + c)] = scratch[c];
        }
    }
}

/// Buffers for the product of P frames' Gaussians over `[u; y; orientation]`.
#[derive(Debug, Clone)]
pub struct Product {
    input_dim: usize,
    world_mu: Vec<DVector<f64>>,
    world_q: Vec<[f64; 4]>,
    world_sigma: Vec<DMatrix<f64>>,
    column: Vec<f64>,
    s: DMatrix<f64>,
    chol: DMatrix<f64>,
    inv: DMatrix<f64>,
    lambda: DMatrix<f64>,
    eta: DVector<f64>,
    diff: DVector<f64>,
}

impl Product {
    /// For Gaussians over `input_dim + out_dim` Euclidean dimensions and an orientation, in
    /// `frames` frames.
    pub fn new(input_dim: usize, out_dim: usize, frames: usize) -> Self {
        let e = input_dim + out_dim;
        let v = e + 3;
        Product {
            input_dim,
            world_mu: vec![DVector::zeros(e); frames],
            world_q: vec![quat::IDENTITY; frames],
            world_sigma: vec![DMatrix::zeros(v, v); frames],
            column: vec![0.0; v],
            s: DMatrix::zeros(v, v),
            chol: DMatrix::zeros(v, v),
            inv: DMatrix::zeros(v, v),
            lambda: DMatrix::zeros(v, v),
            eta: DVector::zeros(v),
            diff: DVector::zeros(v),
        }
    }

    /// Component `i`'s local Gaussians mapped to the world by `frames`: `(A μ_y + b, q_A ⊗ μ_q)`
    /// with `T Σ Tᵀ`, `T = blkdiag(I_u, A, I_3)`.
    fn map_to_world(&mut self, gmm: &TpGmm, i: usize, frames: &[OrientedFrame]) {
        let u = self.input_dim;
        let mu_q = gmm.mu_q.as_ref().expect("an orientation model");
        for (j, f) in frames.iter().enumerate() {
            let d = f.b.len();
            let mu = &gmm.mu[i][j];
            let w = &mut self.world_mu[j];
            w.rows_mut(0, u).copy_from(&mu.rows(0, u));
            w.rows_mut(u, d).gemv(1.0, &f.a, &mu.rows(u, d), 0.0);
            w.rows_mut(u, d).axpy(1.0, &f.b, 1.0);
            self.world_q[j] = quat::mul(f.q, mu_q[i][j]);
            // By hand: nalgebra's gemm on dynamic matrices allocates its packing buffers.
            self.world_sigma[j].copy_from(&gmm.sigma[i][j]);
            rotate_block(&mut self.world_sigma[j], &f.a, u, &mut self.column);
        }
    }

    /// The product of component `i`'s Gaussians in `frames`, into `out`. Starts at frame 1's
    /// world mean, or with `warm` at `out`'s mean (the previous product: the same fixed point
    /// in fewer steps when the frames moved little), and takes Gauss–Newton steps until one is
    /// below `recipe.tol` or `recipe.steps` are taken.
    pub fn run(
        &mut self,
        gmm: &TpGmm,
        i: usize,
        frames: &[OrientedFrame],
        recipe: &Recipe,
        warm: bool,
        out: &mut ManifoldGaussian,
    ) -> Result<ProductResult, NotPositiveDefinite> {
        let ManifoldGaussian { mean, q, sigma } = out;
        self.map_to_world(gmm, i, frames);
        let e = mean.len();
        if !warm {
            mean.copy_from(&self.world_mu[0]);
            *q = self.world_q[0];
        }
        let mut result = ProductResult {
            steps: 0,
            residual: f64::INFINITY,
        };
        let (mut scale, mut last_turn): (f64, [f64; 3]) = (1.0, [0.0; 3]);
        for step in 0..recipe.steps.max(1) {
            self.lambda.fill(0.0);
            self.eta.fill(0.0);
            for j in 0..frames.len() {
                let ac = quat::transport(self.world_q[j], *q);
                self.s.copy_from(&self.world_sigma[j]);
                transport_block(&mut self.s, &ac, e);
                cholesky_into(&self.s, &mut self.chol)?;
                inverse_from_cholesky(&self.chol, &mut self.inv);
                self.diff.rows_mut(0, e).copy_from(&self.world_mu[j]);
                self.diff.rows_mut(0, e).axpy(-1.0, mean, 1.0);
                let l = quat::logmap(self.world_q[j], *q);
                self.diff.rows_mut(e, 3).copy_from_slice(&l);
                self.lambda.zip_apply(&self.inv, |l, i| *l += i);
                self.eta.gemv(1.0, &self.inv, &self.diff, 1.0);
            }
            cholesky_into(&self.lambda, &mut self.chol)?;
            cholesky_solve_in_place(&self.chol, self.eta.as_mut_slice());
            let delta = &self.eta;
            // A turn that goes back over most of the last one means the iteration oscillates
            // (frames that disagree by nearly half a turn): halve the steps until it stops, then
            // lengthen them again. The fixed point is the same.
            let turn = [delta[e], delta[e + 1], delta[e + 2]];
            let back: f64 = (0..3).map(|a| turn[a] * last_turn[a]).sum();
            if back < -0.25 * norm3(last_turn).powi(2) {
                scale = (scale * 0.5).max(MIN_STEP);
            } else {
                scale = (scale * 2.0).min(1.0);
            }
            last_turn = turn;
            let full = delta.rows(0, e).norm().hypot(norm3(turn));
            mean.axpy(scale, &delta.rows(0, e), 1.0);
            let dq = [scale * delta[e], scale * delta[e + 1], scale * delta[e + 2]];
            *q = quat::expmap(dq, *q);
            result = ProductResult {
                steps: step + 1,
                residual: full,
            };
            if result.residual < recipe.tol {
                break;
            }
        }
        inverse_from_cholesky(&self.chol, sigma);
        symmetrize(sigma);
        Ok(result)
    }
}

/// The smallest fraction of a Gauss–Newton step the product takes.
const MIN_STEP: f64 = 1.0 / 64.0;
