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

/// A frame prepared for the information form of eq. 3: `(A_full^-1)^T`, `b_full` and
/// `log |det A|`, computed once per pose.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInverse {
    pub a_inv_t: DMatrix<f64>,
    pub b: DVector<f64>,
    pub log_abs_det: f64,
    work: DMatrix<f64>,
    inverse: DMatrix<f64>,
}

impl FrameInverse {
    pub fn new(v: usize) -> Self {
        FrameInverse {
            a_inv_t: DMatrix::identity(v, v),
            b: DVector::zeros(v),
            log_abs_det: 0.0,
            work: DMatrix::zeros(v, v),
            inverse: DMatrix::zeros(v, v),
        }
    }

    /// Prepares `frame`; fails when `A` is singular. Allocation-free.
    pub fn set(&mut self, frame: &FullFrame) -> Result<(), crate::linalg::Singular> {
        self.log_abs_det = crate::linalg::invert_into(&frame.a, &mut self.inverse, &mut self.work)?;
        self.a_inv_t.tr_copy_from(&self.inverse);
        self.b.copy_from(&frame.b);
        Ok(())
    }
}

/// A component's local Gaussians in information form: `Z^Sigma_ij^-1` and `Z^Sigma_ij^-1 Z^mu_ij`.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalInformation {
    pub precision: Vec<DMatrix<f64>>,
    pub info: Vec<DVector<f64>>,
}

impl LocalInformation {
    pub fn new(
        mu: &[DVector<f64>],
        sigma: &[DMatrix<f64>],
    ) -> Result<Self, (usize, NotPositiveDefinite)> {
        let v = mu[0].len();
        let mut chol = DMatrix::zeros(v, v);
        let (mut precision, mut info) = (vec![], vec![]);
        for (j, (m, s)) in mu.iter().zip(sigma).enumerate() {
            cholesky_into(s, &mut chol).map_err(|e| (j, e))?;
            let mut p = DMatrix::zeros(v, v);
            inverse_from_cholesky(&chol, &mut p);
            info.push(&p * m);
            precision.push(p);
        }
        Ok(LocalInformation { precision, info })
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

    /// Frame j's term of eq. (3) in information form, from component i's local precision and
    /// information and frame j prepared: `Lambda_ij = A_j^-T Z_ij^-1 A_j^-1` and
    /// `eta_ij = Lambda_ij (A_j Z^mu_ij + b_j) = A_j^-T Z_ij^-1 Z^mu_ij + Lambda_ij b_j`. Kept
    /// per frame, so that a frame that moves redoes only its own terms. Allocation-free.
    pub fn frame_terms(
        &mut self,
        local_precision: &DMatrix<f64>,
        local_info: &DVector<f64>,
        frame: &FrameInverse,
        precision_out: &mut DMatrix<f64>,
        info_out: &mut DVector<f64>,
    ) {
        precision_out.quadform_tr_with_workspace(
            &mut self.work,
            1.0,
            &frame.a_inv_t,
            local_precision,
            0.0,
        );
        info_out.gemv(1.0, &frame.a_inv_t, local_info, 0.0);
        info_out.gemv(1.0, precision_out, &frame.b, 1.0);
    }

    /// Eq. (3) from every frame's terms ([`Product::frame_terms`]): `Sigma = (sum_j
    /// Lambda_j)^-1`, `mu = Sigma sum_j eta_j`. One Cholesky per component instead of one per
    /// component and frame. Allocation-free.
    pub fn combine(
        &mut self,
        precisions: &[DMatrix<f64>],
        infos: &[DVector<f64>],
        mu_out: &mut DVector<f64>,
        sigma_out: &mut DMatrix<f64>,
    ) -> Result<(), NotPositiveDefinite> {
        self.precision.fill(0.0);
        self.info.fill(0.0);
        for (lambda, eta) in precisions.iter().zip(infos) {
            self.precision += lambda;
            self.info += eta;
        }
        symmetrize(&mut self.precision);
        cholesky_into(&self.precision, &mut self.chol)?;
        inverse_from_cholesky(&self.chol, sigma_out);
        mu_out.copy_from(&self.info);
        cholesky_solve_in_place(&self.chol, mu_out.as_mut_slice());
        Ok(())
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
