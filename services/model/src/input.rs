//! Driving inputs `u` of the regression: time, the decaying phase of DMP, or task variables.

use skillspring_proto::{InputKind, InputSpec};

/// Phase of the canonical system `tau ds/dt = -alpha s`, s(0) = 1, at time t (Sec. IV of the
/// paper): `s(t) = exp(-alpha t / tau)`, the exact solution, so that any step size agrees.
pub fn phase(t: f64, alpha: f64, tau: f64) -> f64 {
    (-alpha * t / tau).exp()
}

/// Clamps `u` into the training range of `spec` (no-op where the range is not recorded).
pub fn clamp_to_training_range(spec: &InputSpec, u: &mut [f64]) {
    for (k, v) in u.iter_mut().enumerate() {
        if let (Some(&lo), Some(&hi)) = (spec.min.get(k), spec.max.get(k)) {
            *v = v.clamp(lo, hi);
        }
    }
}

/// The one-dimensional input for time-driven kinds at time `t`; `None` for task variables,
/// which come from outside.
pub fn scalar_input(kind: InputKind, t: f64, alpha: f64, tau: f64) -> Option<f64> {
    match kind {
        InputKind::Time => Some(t),
        InputKind::Phase => Some(phase(t, alpha, tau)),
        InputKind::Task => None,
    }
}
