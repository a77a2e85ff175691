//! Candidate frames of reference (task parameters `{A, b}`): `world = A local + b` on the
//! attractor part of `xi = [u; y]`; the input block is the identity (docs/method.md).

use nalgebra::{DMatrix, DVector};
use skillspring_proto::{FrameMatrix, FrameOffset, FrameSpec};

/// One pose of a candidate frame, acting on the D-dimensional attractor.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
}

/// Frames whose `A` has a reciprocal condition number below this are treated as singular:
/// projecting data through their inverse would only amplify rounding.
pub const MIN_RECIPROCAL_CONDITION: f64 = 1e-12;

/// Why a frame was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("A has {rows} rows but the data is {dim}-D (A must be {dim} x {dim})")]
    ARows { rows: usize, dim: usize },
    #[error("A row {row} has {len} entries but the data is {dim}-D (A must be {dim} x {dim})")]
    ARow { row: usize, len: usize, dim: usize },
    #[error("b has {len} entries but the data is {dim}-D")]
    BShape { len: usize, dim: usize },
    #[error("A or b holds a non-finite number")]
    NonFinite,
    #[error("A is not invertible (reciprocal condition number {rcond:.1e})")]
    Singular { rcond: f64 },
    #[error("moving frame has {got} poses but {expected} are needed")]
    PoseCount { got: usize, expected: usize },
    #[error("A has {a} poses but b has {b}")]
    MismatchedPoses { a: usize, b: usize },
}

impl Frame {
    /// The identity frame in D dimensions.
    pub fn identity(dim: usize) -> Self {
        Frame {
            a: DMatrix::identity(dim, dim),
            b: DVector::zeros(dim),
        }
    }

    /// Builds a frame from row-major `A` rows and `b`, checking shape and finiteness.
    pub fn from_rows(a: &[Vec<f64>], b: &[f64], dim: usize) -> Result<Self, FrameError> {
        if a.len() != dim {
            return Err(FrameError::ARows { rows: a.len(), dim });
        }
        if let Some((row, r)) = a.iter().enumerate().find(|(_, r)| r.len() != dim) {
            return Err(FrameError::ARow {
                row,
                len: r.len(),
                dim,
            });
        }
        if b.len() != dim {
            return Err(FrameError::BShape { len: b.len(), dim });
        }
        let frame = Frame {
            a: DMatrix::from_fn(dim, dim, |r, c| a[r][c]),
            b: DVector::from_column_slice(b),
        };
        if frame.a.iter().chain(frame.b.iter()).any(|v| !v.is_finite()) {
            return Err(FrameError::NonFinite);
        }
        Ok(frame)
    }

    /// `A^-1`, refusing ill-conditioned `A` (see [`MIN_RECIPROCAL_CONDITION`]).
    pub fn inverse_a(&self) -> Result<DMatrix<f64>, FrameError> {
        let sv = self.a.clone().singular_values();
        let max = sv.max();
        let min = sv.min();
        let rcond = if max > 0.0 { min / max } else { 0.0 };
        // False for a NaN rcond too, which is refused.
        let well_conditioned = rcond >= MIN_RECIPROCAL_CONDITION;
        if !well_conditioned {
            return Err(FrameError::Singular { rcond });
        }
        // LU with partial pivoting: backward stable, where nalgebra's closed-form inverse for
        // n <= 4 loses digits on ill-conditioned A.
        self.a
            .clone()
            .lu()
            .try_inverse()
            .ok_or(FrameError::Singular { rcond })
    }

    /// Row-major rows of `A`, for files.
    pub fn a_rows(&self) -> Vec<Vec<f64>> {
        (0..self.a.nrows())
            .map(|r| self.a.row(r).iter().copied().collect())
            .collect()
    }
}

/// The poses of one frame spec over `samples` samples: one pose repeated when constant.
pub fn frame_poses(spec: &FrameSpec, dim: usize, samples: usize) -> Result<Vec<Frame>, FrameError> {
    match (&spec.a, &spec.b) {
        (FrameMatrix::Constant(a), FrameOffset::Constant(b)) => {
            let f = Frame::from_rows(a, b, dim)?;
            Ok(vec![f; samples])
        }
        (a, b) => {
            let a_poses: Vec<&Vec<Vec<f64>>> = match a {
                FrameMatrix::Constant(a) => vec![a; samples],
                FrameMatrix::Moving(a) => a.iter().collect(),
            };
            let b_poses: Vec<&Vec<f64>> = match b {
                FrameOffset::Constant(b) => vec![b; samples],
                FrameOffset::Moving(b) => b.iter().collect(),
            };
            if a_poses.len() != b_poses.len() {
                return Err(FrameError::MismatchedPoses {
                    a: a_poses.len(),
                    b: b_poses.len(),
                });
            }
            if a_poses.len() != samples {
                return Err(FrameError::PoseCount {
                    got: a_poses.len(),
                    expected: samples,
                });
            }
            a_poses
                .iter()
                .zip(&b_poses)
                .map(|(a, b)| Frame::from_rows(a, b, dim))
                .collect()
        }
    }
}

/// The spec of a constant frame, for files.
pub fn frame_spec(frame: &Frame) -> FrameSpec {
    FrameSpec {
        a: FrameMatrix::Constant(frame.a_rows()),
        b: FrameOffset::Constant(frame.b.iter().copied().collect()),
    }
}
