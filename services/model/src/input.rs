//! Driving inputs `u` of the regression: time, the decaying phase of DMP, or task variables;
//! and which input goes with which state. Offline reproduction (`reproduce`) and the 1 kHz
//! loop (`skillspring-reproducer`'s `core`) both take their input from [`input_at`], so the
//! phase formula and the clamp have this one home.
//!
//! # Input timing: which u goes with which state
//!
//! One convention, pbdlib's (`benchmark_DS_TP_GMM01`: `t_n = n dt`, n = 1..N): **the command
//! that moves the state at time `t - dt` to the state at time `t` is computed at input time
//! `t`**. In docs/formats.md terms, row n (n = 1..N, `t_n = n dt`) of a `*.repro.json` holds
//! - `input`: [`input_at`] for time `t_n` (the frames file's row n for task variables),
//! - `attractor`, `attractor_cov`, `ddx` (and `stiffness`, `relevance`): computed at that input
//!   from the state *before* the step, `x_{n-1}, dx_{n-1}` (`x_0 = x0`, `dx_0 = 0`, at time 0),
//! - `x`, `dx`: the state the step produces, `x_n`, at time `t_n`,
//!
//! and a moving frame's pose n of a frames file is in force for that step. The loop keeps the
//! same pairing against a real plant: it answers the state measured at skill time `tau`
//! (0 at the state where the motion starts) with the input for `tau + dt`, dt being the
//! joint side's period times the time scale, the time of the state its command will produce.
//! `services/reproducer/tests/online_offline.rs` holds the two to 1e-9 along a whole motion.

use skillspring_proto::{InputKind, InputSpec};

/// Phase of the canonical system `tau ds/dt = -alpha s`, s(0) = 1, at time t (Sec. IV of the
/// paper, docs/method.md, item 9): `s(t) = exp(-alpha t / tau)`, the exact solution, so that any
/// step size agrees.
pub fn phase(t: f64, alpha: f64, tau: f64) -> f64 {
    (-alpha * t / tau).exp()
}

/// Clamps `u` into the training range of `spec` (no-op where the range is not recorded): a
/// motion longer than the demonstrations holds its final attractor, and a task variable
/// outside the demonstrated range is read as the nearest demonstrated one, instead of
/// extrapolating a component's regression.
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

/// The regression input of a reproduction at skill time `t` (see the module doc for which
/// time a command uses): `t` itself, its phase `exp(-alpha t / tau)` with the model's alpha
/// and tau, or the task variables `task` (ignored for time and phase), then clamped into the
/// training range. Writes `u` (U entries; `task` has U entries for task-variable models).
/// Allocation-free.
pub fn input_at(spec: &InputSpec, t: f64, task: &[f64], u: &mut [f64]) {
    match scalar_input(spec.kind, t, spec.phase_alpha, spec.phase_tau) {
        Some(s) => u[0] = s,
        None => u.copy_from_slice(task),
    }
    clamp_to_training_range(spec, u);
}

/// The skill time at which a time-driven motion ends: where its input reaches the end of the
/// training range and the clamp holds the final attractor (the last demonstrated time, or the
/// time the phase decays to its smallest demonstrated value). `None` for task variables, which
/// have no end, and where the range is not recorded.
pub fn motion_end(spec: &InputSpec) -> Option<f64> {
    match spec.kind {
        InputKind::Time => spec.max.first().copied(),
        InputKind::Phase => spec
            .min
            .first()
            .filter(|s| **s > 0.0 && spec.phase_alpha > 0.0)
            .map(|s| -s.ln() * spec.phase_tau / spec.phase_alpha),
        InputKind::Task => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(kind: InputKind, min: f64, max: f64) -> InputSpec {
        InputSpec {
            kind,
            dim: 1,
            phase_alpha: 1.0,
            phase_tau: 2.0,
            min: vec![min],
            max: vec![max],
        }
    }

    #[test]
    fn a_motion_ends_where_its_input_reaches_the_end_of_the_training_range() {
        assert_eq!(motion_end(&spec(InputKind::Time, 0.01, 2.0)), Some(2.0));
        let phase_spec = spec(InputKind::Phase, 0.25, 1.0);
        let end = motion_end(&phase_spec).unwrap();
        assert!((phase(end, 1.0, 2.0) - 0.25).abs() < 1e-15, "{end}");
        let mut u = [0.0];
        input_at(&phase_spec, end + 1.0, &[], &mut u);
        assert_eq!(u[0], 0.25, "clamped from the end on");
        assert_eq!(motion_end(&spec(InputKind::Task, 0.0, 1.0)), None);
        let unrecorded = InputSpec {
            min: vec![],
            max: vec![],
            ..spec(InputKind::Time, 0.0, 0.0)
        };
        assert_eq!(motion_end(&unrecorded), None);
    }
}
