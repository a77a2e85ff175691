//! What the crate's unit tests share: scratch directories and demos.

use std::path::PathBuf;

use skillspring_proto::{Demo, FrameMatrix, FrameOffset, FrameSpec};

/// A fresh, empty directory for one test, unique per process and test name.
pub(crate) fn temp_dir(test: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("skillspring-trainer-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A 2-D demo of the positions `x` in one frame, the identity.
pub(crate) fn planar_demo(x: Vec<Vec<f64>>) -> Demo {
    Demo {
        q: None,
        t: None,
        x,
        dx: None,
        ddx: None,
        input: None,
        frames: vec![FrameSpec {
            a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
            b: FrameOffset::Constant(vec![0.0, 0.0]),
        }],
    }
}
