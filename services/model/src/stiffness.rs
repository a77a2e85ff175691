//! Gains of the virtual spring: constant, or variable stiffness from the GMR covariance
//! (Calinon, Sardellitti, Caldwell, IROS 2010; docs/method.md, item 7).

use nalgebra::{DMatrix, DVector};

use crate::linalg::{spectral_into, symmetric_eigen_in_place};

/// Which gains eq. (1) uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stiffness {
    /// `K^P = kp I`, `K^V = kv I`.
    Constant { kp: f64, kv: f64 },
    /// Stiffness inversely proportional to the attractor's variability, each eigenvalue mapped
    /// affinely from the precision range of the current situation onto `[kp_min, kp_max]`;
    /// `K^V = 2 (K^P)^(1/2)` (critically damped).
    Variable { kp_min: f64, kp_max: f64 },
}

/// Buffers and the precision bounds `q_min`, `q_max` for variable stiffness.
#[derive(Debug, Clone)]
pub struct StiffnessWorkspace {
    q_min: f64,
    q_max: f64,
    matrix: DMatrix<f64>,
    values: DVector<f64>,
    vectors: DMatrix<f64>,
}

impl StiffnessWorkspace {
    pub fn new(d: usize) -> Self {
        StiffnessWorkspace {
            q_min: 0.0,
            q_max: 0.0,
            matrix: DMatrix::zeros(d, d),
            values: DVector::zeros(d),
            vectors: DMatrix::zeros(d, d),
        }
    }

    /// `q_min`, `q_max`: the extreme precision eigenvalues `1/l` over the components'
    /// conditional covariances in the current situation (done when frames change).
    pub fn update_bounds(&mut self, cond_covs: &[DMatrix<f64>]) {
        self.q_min = f64::INFINITY;
        self.q_max = 0.0;
        for s in cond_covs {
            self.matrix.copy_from(s);
            symmetric_eigen_in_place(&mut self.matrix, &mut self.values, &mut self.vectors);
            for &l in self.values.iter() {
                let q = 1.0 / l.max(f64::MIN_POSITIVE);
                self.q_min = self.q_min.min(q);
                self.q_max = self.q_max.max(q);
            }
        }
    }

    pub fn bounds(&self) -> (f64, f64) {
        (self.q_min, self.q_max)
    }

    /// Writes `K^P` and `K^V` for the attractor covariance `cov`.
    pub fn gains(
        &mut self,
        stiffness: Stiffness,
        cov: &DMatrix<f64>,
        kp_out: &mut DMatrix<f64>,
        kv_out: &mut DMatrix<f64>,
    ) {
        match stiffness {
            Stiffness::Constant { kp, kv } => {
                kp_out.fill(0.0);
                kv_out.fill(0.0);
                kp_out.fill_diagonal(kp);
                kv_out.fill_diagonal(kv);
            }
            Stiffness::Variable { kp_min, kp_max } => {
                self.matrix.copy_from(cov);
                symmetric_eigen_in_place(&mut self.matrix, &mut self.values, &mut self.vectors);
                let (q_min, q_max) = (self.q_min, self.q_max);
                let k_of = |l: f64| {
                    let q = 1.0 / l.max(f64::MIN_POSITIVE);
                    let ratio = if q_max > q_min {
                        (q - q_min) / (q_max - q_min)
                    } else {
                        1.0
                    };
                    (kp_min + (kp_max - kp_min) * ratio).clamp(kp_min, kp_max)
                };
                spectral_into(&self.values, &self.vectors, k_of, kp_out);
                spectral_into(
                    &self.values,
                    &self.vectors,
                    |l| 2.0 * k_of(l).sqrt(),
                    kv_out,
                );
            }
        }
    }
}
