//! Wire messages, or parts of them, that several tests build alike: the frames of a reproduce
//! request.

use skillspring_proto::wire::WireFrame;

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
