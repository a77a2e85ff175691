//! Wire messages, or parts of them, that several tests build alike: reproduce requests and
//! their frames.

use skillspring_proto::wire::{CovarianceKind, ReproduceRequest, StiffnessKind, WireFrame};

/// A plan of the latest model in `frames` from `x0`, for `steps` steps (`None`: the default),
/// with `skill reproduce`'s defaults otherwise: the time as the input, constant stiffness,
/// the moment-matched covariance, no stochastic samples.
pub fn plan_request(frames: Vec<WireFrame>, x0: Vec<f64>, steps: Option<u64>) -> ReproduceRequest {
    ReproduceRequest {
        version: 0,
        frames,
        input_dim: 0,
        input: vec![],
        x0,
        dt: None,
        steps,
        stiffness: StiffnessKind::Constant,
        kp_min: None,
        kp_max: None,
        covariance: CovarianceKind::MomentMatched,
        samples: 0,
        seed: 0,
        noise_correlation: None,
    }
}

/// A 2-D frame that stays at `b` with the world's axes (A the identity): the start frame of a
/// planar reach.
pub fn fixed_frame_2d(b: [f64; 2]) -> WireFrame {
    WireFrame {
        moving: false,
        a: vec![1.0, 0.0, 0.0, 1.0],
        b: b.to_vec(),
    }
}

/// A frame given at every step: `a` holds one row-major D x D matrix per step, `b` one
/// D-vector per step.
pub fn moving_frame(a: Vec<f64>, b: Vec<f64>) -> WireFrame {
    WireFrame { moving: true, a, b }
}
