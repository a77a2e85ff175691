//! The attractor transform (eq. 1 and its footnote).

use nalgebra::{DMatrix, DVector};

/// Eq. (1) solved for the attractor: `y = ddx / kp + dx kv / kp + x`, the point a spring of
/// stiffness kp and damping kv must sit at to produce the demonstrated acceleration.
pub fn attractor_sample(
    x: &DVector<f64>,
    dx: &DVector<f64>,
    ddx: &DVector<f64>,
    kp: f64,
    kv: f64,
) -> DVector<f64> {
    x + dx * (kv / kp) + ddx / kp
}

/// Eq. (1) solved for the attractor with matrix gains: `y = x + (K^P)^-1 (ddx + K^V dx)`, the
/// point that spring must sit at (variable stiffness, docs/method.md, item 7). `None` when `K^P` is
/// not positive definite (the gains of [`crate::stiffness`] always are).
pub fn attractor_sample_gains(
    x: &DVector<f64>,
    dx: &DVector<f64>,
    ddx: &DVector<f64>,
    kp: &DMatrix<f64>,
    kv: &DMatrix<f64>,
) -> Option<DVector<f64>> {
    let push = ddx + kv * dx;
    Some(x + kp.clone().cholesky()?.solve(&push))
}
