//! Product of linearly transformed Gaussians (eq. 3): each component's local Gaussians are
//! mapped to the world through their frames and multiplied. No allocation after `new`.

use nalgebra::{DMatrix, DVector};

use crate::frame::Frame;
use crate::linalg::{
    cholesky_into, cholesky_solve_in_place, inverse_from_cholesky, symmetrize, NotPositiveDefinite,
};

/// A frame acting on the whole `xi = [u; y]`: `[[I, 0], [0, A]]` and `[0; b]`.
#[derive(Debug, Clone, PartialEq)]
pub struct FullFrame {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
}

impl FullFrame {
    /// The identity on `xi` of `input_dim + out_dim` dimensions.
    pub fn identity(input_dim: usize, out_dim: usize) -> Self {
        let v = input_dim + out_dim;
        FullFrame {
            a: DMatrix::identity(v, v),
            b: DVector::zeros(v),
        }
    }

    /// Writes `frame` (acting on y) into this full frame; the input block stays the identity.
    pub fn set(&mut self, frame: &Frame) {
        let d = frame.b.len();
        let u = self.b.len() - d;
        self.a.view_mut((u, u), (d, d)).copy_from(&frame.a);
        self.b.rows_mut(u, d).copy_from(&frame.b);
    }

    /// Like [`FullFrame::set`] from a row-major `A` (D*D) and `b` (D).
    pub fn set_rows(&mut self, a_row_major: &[f64], b: &[f64]) {
        let d = b.len();
        let u = self.b.len() - d;
        for r in 0..d {
            for c in 0..d {
                self.a[(u + r, u + c)] = a_row_major[r * d + c];
            }
            self.b[u + r] = b[r];
        }
    }
}

/// Buffers for eq. 3 on V-dimensional Gaussians.
#[derive(Debug, Clone)]
pub struct Product {
    chol: DMatrix<f64>,
    inverse: DMatrix<f64>,
    precision: DMatrix<f64>,
    info: DVector<f64>,
    work: DVector<f64>,
}

impl Product {
    pub fn new(v: usize) -> Self {
        Product {
            chol: DMatrix::zeros(v, v),
            inverse: DMatrix::zeros(v, v),
            precision: DMatrix::zeros(v, v),
            info: DVector::zeros(v),
            work: DVector::zeros(v),
        }
    }

    /// The local Gaussian `N(mu, sigma)` of a frame seen in the world:
    /// `N(A mu + b, A sigma A^T)`.
    pub fn project(
        &mut self,
        frame: &FullFrame,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        mu_out: &mut DVector<f64>,
        sigma_out: &mut DMatrix<f64>,
    ) {
        mu_out.copy_from(&frame.b);
        mu_out.gemv(1.0, &frame.a, mu, 1.0);
        sigma_out.quadform_tr_with_workspace(&mut self.work, 1.0, &frame.a, sigma, 0.0);
        symmetrize(sigma_out);
    }

    /// Eq. (3): `Sigma = (sum_j Sigma_j^-1)^-1`, `mu = Sigma sum_j Sigma_j^-1 mu_j`, for
    /// world-frame Gaussians `(mus[j], sigmas[j])`. One Gaussian is passed through unchanged.
    pub fn multiply(
        &mut self,
        mus: &[DVector<f64>],
        sigmas: &[DMatrix<f64>],
        mu_out: &mut DVector<f64>,
        sigma_out: &mut DMatrix<f64>,
    ) -> Result<(), (usize, NotPositiveDefinite)> {
        if mus.len() == 1 {
            mu_out.copy_from(&mus[0]);
            sigma_out.copy_from(&sigmas[0]);
            return Ok(());
        }
        self.precision.fill(0.0);
        self.info.fill(0.0);
        for (j, (mu, sigma)) in mus.iter().zip(sigmas).enumerate() {
            cholesky_into(sigma, &mut self.chol).map_err(|e| (j, e))?;
            inverse_from_cholesky(&self.chol, &mut self.inverse);
            self.precision += &self.inverse;
            self.info.gemv(1.0, &self.inverse, mu, 1.0);
        }
        cholesky_into(&self.precision, &mut self.chol).map_err(|e| (mus.len(), e))?;
        inverse_from_cholesky(&self.chol, sigma_out);
        mu_out.copy_from(&self.info);
        cholesky_solve_in_place(&self.chol, mu_out.as_mut_slice());
        Ok(())
    }
}
