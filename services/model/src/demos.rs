//! Demonstrations in, training data out: validation of a demos file, derivatives when missing
//! (pbdlib's forward differences, or a local polynomial fit, `smooth`), the attractor transform
//! (eq. 1) and the projection of every sample into every frame (eq. 4); and the judgement of
//! whether derivative noise dominates the attractor samples ([`CheckedDemos::derivative_noise`]).

use nalgebra::{DMatrix, DVector};
use skillspring_proto::{Demo, DemosFile, InputKind};

use crate::attractor::{attractor_sample, attractor_sample_gains};
use crate::frame::{frame_poses, Frame, FrameError};
use crate::input::scalar_input;
use crate::orientation::{check_orientation, DemoOrientation, OrientationProblem};
use crate::smooth::{local_polynomial, SmoothError};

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
    #[error("demo {with} carries q (orientation) but demo {without} does not: a skill's demos carry it all or none")]
    MixedOrientation { with: usize, without: usize },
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
    #[error("smoothing: {0}")]
    Smooth(SmoothError),
    #[error("no positive definite stiffness for sample {sample} (variable stiffness)")]
    Gains { sample: usize },
    #[error("{0}")]
    Orientation(OrientationProblem),
}

/// The attractor gains and input kind a demos file is prepared with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preparation {
    pub kp: f64,
    pub kv: f64,
    pub input: InputKind,
    pub phase_alpha: f64,
}

/// The gains of eq. (1) at one sample, for the attractor of variable stiffness.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleGains {
    pub kp: DMatrix<f64>,
    pub kv: DMatrix<f64>,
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
    /// `dx` or `ddx` was derived from the file's data (not given): smoothing applies to it.
    pub derived: bool,
    /// The hand's orientation and the frames' rotations, when the demo carries `q`.
    pub orientation: Option<DemoOrientation>,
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

/// Positions, velocities and accelerations of a demo, the missing ones derived.
///
/// Without `smooth`: pbdlib's forward differences, `dx` from `x` and `ddx` from `dx`.
/// With `smooth` (a window in seconds) what is derived comes from one local polynomial fit
/// (`smooth::local_polynomial`): when `dx` is missing, `x` is fitted and the fit's value, slope
/// and curvature replace `x` and give `dx` (and `ddx` when missing too), so the three agree;
/// when only `ddx` is missing, the given `dx` is fitted and its slope is `ddx`. What the file
/// gives is kept as given: measured derivatives are the user's, and smoothing them again
/// would only lag them.
fn kinematics(
    t: &[f64],
    x: Vec<DVector<f64>>,
    dx: Option<Vec<DVector<f64>>>,
    ddx: Option<Vec<DVector<f64>>>,
    smooth: Option<f64>,
) -> Result<[Vec<DVector<f64>>; 3], DemoProblem> {
    let Some(window) = smooth else {
        let dx = dx.unwrap_or_else(|| forward_differences(t, &x));
        let ddx = ddx.unwrap_or_else(|| forward_differences(t, &dx));
        return Ok([x, dx, ddx]);
    };
    let fit = |v: &[DVector<f64>]| local_polynomial(t, v, window).map_err(DemoProblem::Smooth);
    Ok(match (dx, ddx) {
        (Some(dx), Some(ddx)) => [x, dx, ddx],
        (None, ddx) => {
            let s = fit(&x)?;
            [s.x, s.dx, ddx.unwrap_or(s.ddx)]
        }
        (Some(dx), None) => {
            let s = fit(&dx)?;
            [x, dx, s.dx]
        }
    })
}

fn check_demo(
    demo: &Demo,
    dt: f64,
    names: &[String],
    dim: usize,
    input: InputKind,
    smooth: Option<f64>,
) -> Result<CheckedDemo, DemoProblem> {
    let n = demo.x.len();
    if n == 0 {
        return Err(DemoProblem::Empty);
    }
    if n < 2 {
        return Err(DemoProblem::TooShort { rows: n });
    }
    let t = sample_times(demo.t.as_deref(), n, dt)?;
    let x = rows_to_vectors("x", &demo.x, dim, n, "x")?;
    let given = |field, rows: &Option<Vec<Vec<f64>>>| {
        rows.as_ref()
            .map(|r| rows_to_vectors(field, r, dim, n, "x"))
            .transpose()
    };
    let (dx, ddx) = (given("dx", &demo.dx)?, given("ddx", &demo.ddx)?);
    let derived = dx.is_none() || ddx.is_none();
    let [x, dx, ddx] = kinematics(&t, x, dx, ddx, smooth)?;
    let task_input = match (&demo.input, input) {
        (Some(rows), InputKind::Task) => {
            let width = rows.first().map_or(0, Vec::len).max(1);
            Some(rows_to_vectors("input", rows, width, n, "x")?)
        }
        (None, InputKind::Task) => return Err(DemoProblem::MissingInput),
        (Some(_), kind) => return Err(DemoProblem::UnexpectedInput(kind)),
        (None, _) => None,
    };
    let frames = checked_frames(demo, names, dim, n)?;
    let orientation = demo
        .q
        .as_ref()
        .map(|q| check_orientation(q, &frames, names, n))
        .transpose()
        .map_err(DemoProblem::Orientation)?;
    Ok(CheckedDemo {
        orientation,
        t,
        x,
        dx,
        ddx,
        input: task_input,
        frames,
        derived,
    })
}

/// A demo's sample times: its own `t` (one per row, finite, increasing), or `dt` apart.
fn sample_times(t: Option<&[f64]>, n: usize, dt: f64) -> Result<Vec<f64>, DemoProblem> {
    Ok(match t {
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
            t.to_vec()
        }
        None => (1..=n).map(|i| i as f64 * dt).collect(),
    })
}

/// A demo's frames, one pose per sample each, every pose invertible.
fn checked_frames(
    demo: &Demo,
    names: &[String],
    dim: usize,
    n: usize,
) -> Result<Vec<Vec<Frame>>, DemoProblem> {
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
    Ok(frames)
}

/// Checks a demos file: shapes, finite numbers, increasing time, frames, and the input the
/// skill is driven by; missing derivatives by pbdlib's forward differences.
pub fn check_demos(file: &DemosFile, input: InputKind) -> Result<CheckedDemos, DemosError> {
    check_demos_smoothed(file, input, None)
}

/// [`check_demos`], with missing derivatives from a local polynomial fit over `smooth`
/// seconds when it is given (see `kinematics`); a demo too short to smooth is an error.
pub fn check_demos_smoothed(
    file: &DemosFile,
    input: InputKind,
    smooth: Option<f64>,
) -> Result<CheckedDemos, DemosError> {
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
        let checked = check_demo(demo, file.dt, &file.frames, dim, input, smooth)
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
    let with = demos.iter().position(|d| d.orientation.is_some());
    let without = demos.iter().position(|d| d.orientation.is_none());
    if let (Some(with), Some(without)) = (with, without) {
        return Err(DemosError::MixedOrientation { with, without });
    }
    Ok(CheckedDemos {
        dt: file.dt,
        frame_names: file.frames.clone(),
        out_dim: dim,
        demos,
    })
}

/// Above this ratio of sample-to-sample changes, attractor over positions, derivative noise
/// dominates the attractor samples. Measured on 6 demos of the synthetic reach (2 s at 100 Hz,
/// kp = 100; `tests/smoothing.rs` prints them): clean demos give 1.00, with 2 mm of
/// position noise forward differences give 178.6, smoothing over 0.15 s 1.63, over 0.2 s 1.10. A clean motion
/// reaches 10 only with content near 5 Hz at kp = 100 (`|1 - w^2/kp + i w kv/kp| = 10`), where
/// the attractor legitimately runs far ahead of the hand; the limit sits between, nearer the
/// clean side, so that a few millimetres of noise at 100 Hz fire it.
pub const NOISE_RATIO_LIMIT: f64 = 10.0;

/// How much the attractor samples of eq. (1) change from one sample to the next, relative to
/// the positions they come from: a measure of derivative noise (see [`NOISE_RATIO_LIMIT`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DerivativeNoise {
    /// `RMS(y_{n+1} - y_n) / RMS(x_{n+1} - x_n)`, pooled over the demos.
    pub ratio: f64,
    /// Some demo had `dx` or `ddx` derived, so smoothing applies to it.
    pub derived: bool,
}

impl DerivativeNoise {
    /// The attractor's variation is mostly derivative noise.
    pub fn dominates(&self) -> bool {
        self.ratio > NOISE_RATIO_LIMIT
    }
}

impl CheckedDemos {
    /// The attractor's sample-to-sample variation relative to the positions'
    /// (`y = x + dx kv/kp + ddx/kp`, eq. 1 solved for y). A noise-free motion of frequency w gives about
    /// `|1 - w^2/kp + i w kv/kp|`, near 1 for motions slower than sqrt(kp); forward
    /// differences multiply position noise by ~`sqrt(20)/(kp dt^2)` in y. The changes into
    /// each demo's last two samples are left out: there pbdlib's estimator sets the
    /// derivatives to 0 by convention, a step that is not noise. `None` when the positions do
    /// not move (nothing to compare with).
    pub fn derivative_noise(&self, kp: f64, kv: f64) -> Option<DerivativeNoise> {
        let (mut dy2, mut dx2) = (0.0, 0.0);
        for demo in &self.demos {
            let n = demo.x.len();
            let pairs = if n > 3 { n - 3 } else { n - 1 };
            let y = |i: usize| attractor_sample(&demo.x[i], &demo.dx[i], &demo.ddx[i], kp, kv);
            let mut previous = y(0);
            for i in 0..pairs {
                let next = y(i + 1);
                dy2 += (&next - &previous).norm_squared();
                dx2 += (&demo.x[i + 1] - &demo.x[i]).norm_squared();
                previous = next;
            }
        }
        (dx2 > 0.0).then(|| DerivativeNoise {
            ratio: (dy2 / dx2).sqrt(),
            derived: self.demos.iter().any(|d| d.derived),
        })
    }

    /// U: 1 for time and phase, the task variables' width otherwise.
    /// Whether the demos carry orientation (all or none do, once checked).
    pub fn has_orientation(&self) -> bool {
        self.demos.iter().all(|d| d.orientation.is_some())
    }

    /// The orientation of every sample in every frame, in training-data order, when the demos
    /// carry it.
    pub fn local_orientations(&self) -> Option<Vec<Vec<[f64; 4]>>> {
        let orientations: Option<Vec<&DemoOrientation>> =
            self.demos.iter().map(|d| d.orientation.as_ref()).collect();
        Some(crate::orientation::local_orientations(
            orientations?,
            self.frame_names.len(),
        ))
    }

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

    /// Attractor samples (eq. 1, the constant gains of `prep`) projected into every frame
    /// (eq. 4): `X_nj = [u_n; A_nj^-1 (y_n - b_nj)]`.
    pub fn training_data(&self, prep: &Preparation) -> Result<TrainingData, DemosError> {
        self.training_data_for_gains(prep, None)
    }

    /// [`CheckedDemos::training_data`] with the attractor of each sample solved for its own
    /// gains, `gains[i][n]` = (K^P, K^V) of demo i at sample n (variable stiffness); `None`:
    /// the constant gains of `prep`.
    pub fn training_data_for_gains(
        &self,
        prep: &Preparation,
        gains: Option<&[Vec<SampleGains>]>,
    ) -> Result<TrainingData, DemosError> {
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
                let (x, dx, ddx) = (&demo.x[n], &demo.dx[n], &demo.ddx[n]);
                let y = match gains {
                    None => attractor_sample(x, dx, ddx, prep.kp, prep.kv),
                    Some(gains) => gains
                        .get(i)
                        .and_then(|g| g.get(n))
                        .and_then(|g| attractor_sample_gains(x, dx, ddx, &g.kp, &g.kv))
                        .ok_or(DemosError::Demo {
                            demo: i,
                            problem: DemoProblem::Gains { sample: n },
                        })?,
                };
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
