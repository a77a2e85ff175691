//! A demo's orientation, checked (unit quaternions, frames that rotate), and every sample's
//! orientation seen from each candidate frame: `q_nj = q_A_nj⁻¹ ⊗ q_n` (docs/method.md, item 12).

use skillspring_proto::{quat, Rows};

use super::{frame_quaternion, NotARotation};
use crate::frame::Frame;

/// A demo's orientation: the hand's, and each frame's rotation, per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOrientation {
    /// `q[n]`, unit.
    pub q: Vec<[f64; 4]>,
    /// `frames[j][n]`: `q_A` of frame j at sample n.
    pub frames: Vec<Vec<[f64; 4]>>,
}

/// What is wrong with a demo's orientation. Samples are 0-based rows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OrientationProblem {
    #[error("q has {rows} rows but x has {expected}")]
    Rows { rows: usize, expected: usize },
    #[error("q sample {sample} has {width} entries; a quaternion is x, y, z, w")]
    Width { sample: usize, width: usize },
    #[error("q sample {sample}: {reason}")]
    NotUnit { sample: usize, reason: String },
    #[error("frame {frame} ({name}) at sample {sample}: {error}")]
    Frame {
        frame: usize,
        name: String,
        sample: usize,
        error: NotARotation,
    },
}

/// Checks a demo's `q` against its `n` samples and its frames' poses: every row a quaternion
/// within 1 % of unit norm (then normalised; the sign is free), every frame's A a rotation.
pub fn check_orientation(
    q: &Rows,
    frames: &[Vec<Frame>],
    names: &[String],
    n: usize,
) -> Result<DemoOrientation, OrientationProblem> {
    if q.len() != n {
        return Err(OrientationProblem::Rows {
            rows: q.len(),
            expected: n,
        });
    }
    let mut unit = Vec::with_capacity(n);
    for (sample, row) in q.iter().enumerate() {
        let &[x, y, z, w] = row.as_slice() else {
            return Err(OrientationProblem::Width {
                sample,
                width: row.len(),
            });
        };
        let not_unit = |reason: String| OrientationProblem::NotUnit { sample, reason };
        if quat::quaternion_norm([x, y, z, w]) == 0.0 {
            return Err(not_unit("the quaternion is zero".into()));
        }
        unit.push(quat::unit_quaternion([x, y, z, w]).map_err(not_unit)?);
    }
    let mut rotations = Vec::with_capacity(frames.len());
    for (j, poses) in frames.iter().enumerate() {
        let mut qs: Vec<[f64; 4]> = Vec::with_capacity(poses.len());
        for (sample, pose) in poses.iter().enumerate() {
            let same = sample > 0 && poses[sample - 1].a == pose.a;
            let q_a = match qs.last() {
                Some(&last) if same => last,
                _ => frame_quaternion(&pose.a).map_err(|error| OrientationProblem::Frame {
                    frame: j,
                    name: names[j].clone(),
                    sample,
                    error,
                })?,
            };
            qs.push(q_a);
        }
        rotations.push(qs);
    }
    Ok(DemoOrientation {
        q: unit,
        frames: rotations,
    })
}

/// `q[j][n]` over the samples of `demos` in order (the columns of the training data):
/// each sample's orientation in frame j, `q_A_nj⁻¹ ⊗ q_n`.
pub fn local_orientations<'a>(
    demos: impl IntoIterator<Item = &'a DemoOrientation>,
    frames: usize,
) -> Vec<Vec<[f64; 4]>> {
    let mut local = vec![Vec::new(); frames];
    for demo in demos {
        for (j, out) in local.iter_mut().enumerate() {
            out.extend(
                demo.q
                    .iter()
                    .zip(&demo.frames[j])
                    .map(|(&q, &q_a)| quat::mul(quat::conjugate(q_a), q)),
            );
        }
    }
    local
}
