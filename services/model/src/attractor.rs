//! The attractor transform (eq. 1 and its footnote).

use nalgebra::DVector;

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
