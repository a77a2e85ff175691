//! Orientation (docs/method.md, item 12): the TP-GMM over `[u; y; orientation]` on
//! R^(U+D) × S³, with pbdlib's Riemannian recipe. The Euclidean blocks are those of the
//! position-only model; the orientation block is a unit quaternion mean per component and
//! frame, and its covariance lives in the tangent space there (3-D, body coordinates).
//!
//! Training: [`init_kbins`], then [`fit`] (EM in the tangent spaces, Gauss–Newton means).
//! Reproduction: [`Product`] (eq. 3 on the manifold), then [`ManifoldGmr`] (eq. 2 on the
//! manifold). Both are allocation-free after `new` and run a fixed iteration budget, so the
//! real-time tick uses them as the offline reproduction does.

// Indices name the paper's i (component), j (frame) and n (sample) across several arrays.
#![allow(clippy::needless_range_loop)]

mod data;
mod em;
mod gmr;
mod init;
mod product;
#[cfg(test)]
mod tests;
mod tick;

pub use data::{check_orientation, local_orientations, DemoOrientation, OrientationProblem};
pub use em::{e_step, fit};
pub use gmr::{ManifoldGmr, ManifoldPrediction};
pub use init::{init, init_kbins};
pub use product::{ManifoldGaussian, OrientedFrame, Product, ProductResult};
pub use tick::{integrate, OrientationCommand, OrientationTick};

use nalgebra::DMatrix;
use skillspring_proto::quat;

use crate::demos::TrainingData;

/// Samples projected into every candidate frame, with their orientation: the data of the
/// Riemannian EM.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedData<'a> {
    /// The Euclidean blocks `[u; y]`, as for a position-only skill.
    pub data: &'a TrainingData,
    /// `q[j][n]`: sample n's orientation in frame j, `q_A_nj⁻¹ ⊗ q_n`.
    pub q: &'a [Vec<[f64; 4]>],
}

/// The choices of item 12 that pbdlib's own demo makes differently (see [`Recipe::PBDLIB`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recipe {
    /// Gauss–Newton steps per M-step mean, per product and per GMR estimate, at most.
    pub steps: usize,
    /// A step below this ends the iteration early (0: never).
    pub tol: f64,
    /// Regularisation of the orientation block's covariance (the Euclidean blocks take the
    /// training's `reg`).
    pub reg: f64,
    /// pbdlib's demo: the M-step's covariance from the differences at the mean before its
    /// last update, and the GMR covariance without `− û ûᵀ` and without regularisation.
    pub pbdlib: bool,
}

impl Recipe {
    /// Item 12: at most 10 steps, stopping below 1e-14 (EM); reg 1e-4. Reproduction takes
    /// [`Recipe::reproduction`].
    pub const DEFAULT: Recipe = Recipe {
        steps: 10,
        tol: 1e-14,
        reg: 1e-4,
        pbdlib: false,
    };
    /// pbdlib-matlab's `demo_Riemannian_S3_GMR02`: exactly 10 steps, no early stop.
    pub const PBDLIB: Recipe = Recipe {
        steps: 10,
        tol: 0.0,
        reg: 1e-4,
        pbdlib: true,
    };

    /// The recipe of the product and GMR: steps stop below 1e-12, within a budget of
    /// [`REPRODUCTION_STEPS`] (the product converges linearly, faster the closer the frames'
    /// means; warm-started, as the tick does, it takes one to three steps).
    pub fn reproduction(self) -> Recipe {
        if self.pbdlib {
            self
        } else {
            Recipe {
                tol: 1e-12,
                steps: REPRODUCTION_STEPS,
                ..self
            }
        }
    }
}

/// The Gauss–Newton budget of a product or a GMR estimate in reproduction.
pub const REPRODUCTION_STEPS: usize = 30;

/// How far `AᵀA` may be from the identity for A to count as a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Why a frame cannot carry an orientation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NotARotation {
    #[error("orientation needs 3-D frames, this one is {dim}-D")]
    Dim { dim: usize },
    #[error("A scales or shears (|AᵀA − I| = {off:.1e}): a skill with orientation needs frames whose A is a rotation")]
    NotOrthogonal { off: f64 },
    #[error("A reflects (det A = {det:.3}): a skill with orientation needs frames whose A is a rotation")]
    Reflection { det: f64 },
}

/// The unit quaternion `q_A` of a frame's A, which must be a rotation.
pub fn frame_quaternion(a: &DMatrix<f64>) -> Result<[f64; 4], NotARotation> {
    if a.nrows() != 3 || a.ncols() != 3 {
        return Err(NotARotation::Dim { dim: a.nrows() });
    }
    rotation_quaternion(&[0, 1, 2, 3, 4, 5, 6, 7, 8].map(|k| a[(k / 3, k % 3)]))
}

/// The unit quaternion of a row-major 3 x 3 rotation, or why it is not one. Allocation-free.
pub fn rotation_quaternion(m: &[f64; 9]) -> Result<[f64; 4], NotARotation> {
    let mut off: f64 = 0.0;
    for r in 0..3 {
        for c in 0..3 {
            let dot: f64 = (0..3).map(|k| m[3 * k + r] * m[3 * k + c]).sum();
            off = off.max((dot - if r == c { 1.0 } else { 0.0 }).abs());
        }
    }
    if off.is_nan() || off > ROTATION_TOLERANCE {
        return Err(NotARotation::NotOrthogonal { off });
    }
    let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6]);
    if det < 0.0 {
        return Err(NotARotation::Reflection { det });
    }
    Ok(quat::quaternion_of(m))
}

/// `|v|` of a tangent vector.
pub(crate) fn norm3(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// `m v` for a row-major 3 x 3 `m`.
pub(crate) fn mat3_vec(m: &[f64; 9], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| m[3 * r] * v[0] + m[3 * r + 1] * v[1] + m[3 * r + 2] * v[2])
}
