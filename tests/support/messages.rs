//! Wire messages, or parts of them, that several tests build alike: reproduce requests and
//! their frames.

use skillspring_proto::wire::{ReproduceRequest, WireFrame};

/// A plan of the latest model in `frames` from `x0`, for `steps` steps (`None`: the default),
/// with `skill reproduce`'s defaults otherwise ([`ReproduceRequest::new`]).
pub fn plan_request(frames: Vec<WireFrame>, x0: Vec<f64>, steps: Option<u64>) -> ReproduceRequest {
    ReproduceRequest {
        steps,
        ..ReproduceRequest::new(frames, x0)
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
