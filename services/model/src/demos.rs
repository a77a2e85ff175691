//! Demonstrations in, training data out: validation of a demos file, derivatives when missing,
//! the attractor transform (eq. 1) and the projection of every sample into every frame (eq. 4).

use nalgebra::{DMatrix, DVector};
use skillspring_proto::{Demo, DemosFile, InputKind};

use crate::attractor::attractor_sample;
use crate::frame::{frame_poses, Frame, FrameError};
use crate::input::scalar_input;

/// What is wrong with a demos file. Indexes are 0-based, as in the JSON arrays.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DemosError {
    #[error("dt must be a positive finite number, got {0}")]
    BadDt(f64),
    #[error("the file holds no demonstrations")]
    NoDemos,
    #[error(
        "no candidate frames are named (give at least one; an identity frame if none applies)"
    )]
    NoFrames,
    #[error("demo {demo}: {problem}")]
    Demo { demo: usize, problem: DemoProblem },
}

/// What is wrong with one demonstration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DemoProblem {
    #[error("x is empty")]
    Empty,
    #[error("x has {rows} rows but at least 2 samples are needed")]
    TooShort { rows: usize },
    #[error("{field} has {rows} rows but {reference} has {expected}")]
    Rows {
        field: &'static str,
        rows: usize,
        reference: &'static str,
        expected: usize,
    },
    #[error("{field} row {row} has {width} columns but {expected} are needed")]
    Width {
        field: &'static str,
        row: usize,
        width: usize,
        expected: usize,
    },
    #[error("{field} row {row} holds a non-finite number")]
    NonFinite { field: &'static str, row: usize },
    #[error("t is not increasing at row {row}")]
    TimeNotIncreasing { row: usize },
    #[error("{got} frames given but the file names {expected}")]
    FrameCount { got: usize, expected: usize },
    #[error("frame {frame} ({name}): {error}")]
    Frame {
        frame: usize,
        name: String,
        error: FrameError,
    },
    #[error("frame {frame} ({name}) at sample {sample}: {error}")]
    FramePose {
        frame: usize,
        name: String,
        sample: usize,
        error: FrameError,
    },
    #[error("input is required when the skill is driven by task variables (input = \"task\")")]
    MissingInput,
    #[error(
        "input is given but the skill is driven by {0:?}; drop it or train with input = \"task\""
    )]
    UnexpectedInput(InputKind),
}

/// The attractor gains and input kind a demos file is prepared with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preparation {
    pub kp: f64,
    pub kv: f64,
    pub input: InputKind,
    pub phase_alpha: f64,
}

/// Samples projected into every candidate frame: the data of the TP-GMM EM.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingData {
    /// U, the dimension of the input.
    pub input_dim: usize,
    /// D, the dimension of the attractor.
    pub out_dim: usize,
    /// `local[j]` is V x N: column n is `X_nj = A_nj^-1 (xi_n - b_nj)`.
    pub local: Vec<DMatrix<f64>>,
    /// Number of samples of each demo, in order.
    pub demo_lengths: Vec<usize>,
}

impl TrainingData {
    pub fn samples(&self) -> usize {
        self.local[0].ncols()
    }
    pub fn frames(&self) -> usize {
        self.local.len()
    }
    /// V = U + D.
    pub fn dim(&self) -> usize {
        self.input_dim + self.out_dim
    }
}

/// A demonstration with every field present and checked, in nalgebra form.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedDemo {
    pub t: Vec<f64>,
    pub x: Vec<DVector<f64>>,
    pub dx: Vec<DVector<f64>>,
    pub ddx: Vec<DVector<f64>>,
    /// Task variables (N x U), when given.
    pub input: Option<Vec<DVector<f64>>>,
    /// `frames[j][n]`: pose of frame j at sample n.
    pub frames: Vec<Vec<Frame>>,
}

/// Everything a demos file says, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedDemos {
    pub dt: f64,
    pub frame_names: Vec<String>,
    pub out_dim: usize,
    pub demos: Vec<CheckedDemo>,
}

fn rows_to_vectors(
    field: &'static str,
    rows: &[Vec<f64>],
    width: usize,
    expected_rows: usize,
    reference: &'static str,
) -> Result<Vec<DVector<f64>>, DemoProblem> {
    if rows.len() != expected_rows {
        return Err(DemoProblem::Rows {
            field,
            rows: rows.len(),
            reference,
            expected: expected_rows,
        });
    }
    rows.iter()
        .enumerate()
        .map(|(row, r)| {
            if r.len() != width {
                return Err(DemoProblem::Width {
                    field,
                    row,
                    width: r.len(),
                    expected: width,
                });
            }
            if r.iter().any(|v| !v.is_finite()) {
                return Err(DemoProblem::NonFinite { field, row });
            }
            Ok(DVector::from_column_slice(r))
        })
        .collect()
}

/// Forward differences, `d_n = (v_{n+1} - v_n) / (t_{n+1} - t_n)`, with the last sample's
/// derivative 0: pbdlib's estimator, so that a file without `dx`/`ddx` trains like pbdlib.
pub fn forward_differences(t: &[f64], v: &[DVector<f64>]) -> Vec<DVector<f64>> {
    let n = v.len();
    (0..n)
        .map(|i| {
            if i + 1 < n {
                (&v[i + 1] - &v[i]) / (t[i + 1] - t[i])
            } else {
                DVector::zeros(v[i].len())
            }
        })
        .collect()
}

fn check_demo(
    demo: &Demo,
    dt: f64,
    names: &[String],
    dim: usize,
    input: InputKind,
) -> Result<CheckedDemo, DemoProblem> {
    let n = demo.x.len();
    if n == 0 {
        return Err(DemoProblem::Empty);
    }
    if n < 2 {
        return Err(DemoProblem::TooShort { rows: n });
    }
    let t = match &demo.t {
        Some(t) => {
            if t.len() != n {
                return Err(DemoProblem::Rows {
                    field: "x",
                    rows: n,
                    reference: "t",
                    expected: t.len(),
                });
            }
            if let Some(row) = t.iter().position(|v| !v.is_finite()) {
                return Err(DemoProblem::NonFinite { field: "t", row });
            }
            if let Some(row) = (1..n).find(|&i| t[i] <= t[i - 1]) {
                return Err(DemoProblem::TimeNotIncreasing { row });
            }
            t.clone()
        }
        None => (1..=n).map(|i| i as f64 * dt).collect(),
    };
    let x = rows_to_vectors("x", &demo.x, dim, n, "x")?;
    let dx = match &demo.dx {
        Some(dx) => rows_to_vectors("dx", dx, dim, n, "x")?,
        None => forward_differences(&t, &x),
    };
    let ddx = match &demo.ddx {
        Some(ddx) => rows_to_vectors("ddx", ddx, dim, n, "x")?,
        None => forward_differences(&t, &dx),
    };
    let task_input = match (&demo.input, input) {
        (Some(rows), InputKind::Task) => {
            let width = rows.first().map_or(0, Vec::len).max(1);
            Some(rows_to_vectors("input", rows, width, n, "x")?)
        }
        (None, InputKind::Task) => return Err(DemoProblem::MissingInput),
        (Some(_), kind) => return Err(DemoProblem::UnexpectedInput(kind)),
        (None, _) => None,
    };
    if demo.frames.len() != names.len() {
        return Err(DemoProblem::FrameCount {
            got: demo.frames.len(),
            expected: names.len(),
        });
    }
    let mut frames = Vec::with_capacity(names.len());
    for (j, spec) in demo.frames.iter().enumerate() {
        let poses = frame_poses(spec, dim, n).map_err(|error| DemoProblem::Frame {
            frame: j,
            name: names[j].clone(),
            error,
        })?;
        // Every pose must be invertible (data is projected through A^-1); a constant frame's
        // poses are one pose repeated, checked once.
        for (sample, pose) in poses.iter().enumerate() {
            if sample > 0 && poses[sample - 1].a == pose.a {
                continue;
            }
            pose.inverse_a().map_err(|error| DemoProblem::FramePose {
                frame: j,
                name: names[j].clone(),
                sample,
                error,
            })?;
        }
        frames.push(poses);
    }
    Ok(CheckedDemo {
        t,
        x,
        dx,
        ddx,
        input: task_input,
        frames,
    })
}

/// Checks a demos file: shapes, finite numbers, increasing time, frames, and the input the
/// skill is driven by.
pub fn check_demos(file: &DemosFile, input: InputKind) -> Result<CheckedDemos, DemosError> {
    if !(file.dt > 0.0 && file.dt.is_finite()) {
        return Err(DemosError::BadDt(file.dt));
    }
    if file.demos.is_empty() {
        return Err(DemosError::NoDemos);
    }
    if file.frames.is_empty() {
        return Err(DemosError::NoFrames);
    }
    let dim = file.demos[0].x.first().map_or(0, Vec::len);
    if dim == 0 {
        return Err(DemosError::Demo {
            demo: 0,
            problem: DemoProblem::Empty,
        });
    }
    let mut demos = Vec::with_capacity(file.demos.len());
    for (i, demo) in file.demos.iter().enumerate() {
        let checked = check_demo(demo, file.dt, &file.frames, dim, input)
            .map_err(|problem| DemosError::Demo { demo: i, problem })?;
        if let (Some(first), Some(this)) = (
            demos.first().and_then(|d: &CheckedDemo| d.input.as_ref()),
            checked.input.as_ref(),
        ) {
            if first[0].len() != this[0].len() {
                return Err(DemosError::Demo {
                    demo: i,
                    problem: DemoProblem::Width {
                        field: "input",
                        row: 0,
                        width: this[0].len(),
                        expected: first[0].len(),
                    },
                });
            }
        }
        demos.push(checked);
    }
    Ok(CheckedDemos {
        dt: file.dt,
        frame_names: file.frames.clone(),
        out_dim: dim,
        demos,
    })
}

impl CheckedDemos {
    /// U: 1 for time and phase, the task variables' width otherwise.
    pub fn input_dim(&self) -> usize {
        self.demos[0].input.as_ref().map_or(1, |u| u[0].len())
    }

    /// Mean duration of the demonstrations: the `tau` of the phase system at reproduction.
    pub fn mean_duration(&self) -> f64 {
        self.demos.iter().map(|d| d.t[d.t.len() - 1]).sum::<f64>() / self.demos.len() as f64
    }

    /// Samples in the longest demonstration.
    pub fn longest(&self) -> usize {
        self.demos.iter().map(|d| d.t.len()).max().unwrap_or(0)
    }

    /// The inputs `u_n` of one demo. For the phase each demo uses its own duration as tau, so
    /// demos of different speeds line up (the point of a phase variable).
    pub fn inputs(&self, demo: &CheckedDemo, prep: &Preparation) -> Vec<DVector<f64>> {
        match &demo.input {
            Some(u) => u.clone(),
            None => {
                let tau = demo.t[demo.t.len() - 1];
                demo.t
                    .iter()
                    .map(|&t| {
                        // Time and phase both have a scalar input; Task always has `demo.input`.
                        let u = scalar_input(prep.input, t, prep.phase_alpha, tau).unwrap_or(t);
                        DVector::from_element(1, u)
                    })
                    .collect()
            }
        }
    }

    /// Attractor samples (eq. 1) projected into every frame (eq. 4):
    /// `X_nj = [u_n; A_nj^-1 (y_n - b_nj)]`.
    pub fn training_data(&self, prep: &Preparation) -> Result<TrainingData, DemosError> {
        let u_dim = self.input_dim();
        let d = self.out_dim;
        let total: usize = self.demos.iter().map(|d| d.t.len()).sum();
        let p = self.frame_names.len();
        let mut local = vec![DMatrix::zeros(u_dim + d, total); p];
        let mut col = 0;
        for (i, demo) in self.demos.iter().enumerate() {
            let inputs = self.inputs(demo, prep);
            // A^-1 of the previous pose of each frame: constant frames are inverted once.
            let mut inverses: Vec<Option<(usize, DMatrix<f64>)>> = vec![None; demo.frames.len()];
            for n in 0..demo.t.len() {
                let y = attractor_sample(&demo.x[n], &demo.dx[n], &demo.ddx[n], prep.kp, prep.kv);
                for (j, poses) in demo.frames.iter().enumerate() {
                    let pose = &poses[n];
                    let reuse = matches!(&inverses[j], Some((m, _)) if poses[*m].a == pose.a);
                    if !reuse {
                        let a_inv = pose.inverse_a().map_err(|error| DemosError::Demo {
                            demo: i,
                            problem: DemoProblem::FramePose {
                                frame: j,
                                name: self.frame_names[j].clone(),
                                sample: n,
                                error,
                            },
                        })?;
                        inverses[j] = Some((n, a_inv));
                    }
                    let (_, a_inv) = inverses[j].as_ref().expect("set just above");
                    let y_local = a_inv * (&y - &pose.b);
                    let mut c = local[j].column_mut(col);
                    c.rows_mut(0, u_dim).copy_from(&inputs[n]);
                    c.rows_mut(u_dim, d).copy_from(&y_local);
                }
                col += 1;
            }
        }
        Ok(TrainingData {
            input_dim: u_dim,
            out_dim: d,
            local,
            demo_lengths: self.demos.iter().map(|d| d.t.len()).collect(),
        })
    }
}
