//! Offline reproduction in a situation: the [`Reproducer`] ticked along a time grid from `x0`,
//! integrating eq. (1) as pbdlib's `reproduction_DS`, optionally with stochastic attractor
//! paths (Fig. 1 right).

use nalgebra::{DMatrix, DVector};
use skillspring_proto::{FramesFile, InputKind, ReproFile, Rows, SampledPath, TrainingSettings};

use crate::ds::{acceleration, integrate};
use crate::frame::{frame_poses, Frame, FrameError};
use crate::gmr::CovarianceForm;
use crate::input::input_at;
use crate::linalg::cholesky_into;
use crate::model::TrainedModel;
use crate::orientation::{self, OrientationCommand};
use crate::realtime::{Command, Reproducer, ReproducerError, ReproducerOptions, GMR_REG};
use crate::rng::Rng;
use crate::stiffness::Stiffness;

/// Longest offline reproduction: 1000 s at 1 kHz (its file is already about a gigabyte).
pub const MAX_STEPS: usize = 1_000_000;
/// Most stochastic reproductions in one file.
pub const MAX_SAMPLES: usize = 1000;

/// The frames (and task variables) to reproduce in, per step or held constant.
#[derive(Debug, Clone, PartialEq)]
pub struct Situation {
    /// `frames[j][n]`: pose of frame j at step n (one pose when constant).
    pub frames: Vec<Vec<Frame>>,
    /// Task variables per step (one row when constant); `None` for time and phase.
    pub input: Option<Vec<DVector<f64>>>,
}

impl Situation {
    /// Frames held at one pose each for the whole reproduction, no task variables.
    pub fn fixed(frames: impl IntoIterator<Item = Frame>) -> Self {
        Situation {
            frames: frames.into_iter().map(|f| vec![f]).collect(),
            input: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReproduceError {
    #[error("the situation gives {got} frames but the model has {expected} ({names})")]
    FrameCount {
        got: usize,
        expected: usize,
        names: String,
    },
    #[error("frame {frame} ({name}): {error}")]
    Frame {
        frame: usize,
        name: String,
        error: FrameError,
    },
    #[error("x0 has {got} entries but the model is {expected}-D")]
    X0 { got: usize, expected: usize },
    #[error("q0: {0}")]
    Q0(String),
    #[error("x0 holds a non-finite number")]
    X0NotFinite,
    #[error(
        "the model is driven by task variables: the frames file needs `input` ({dim} per row)"
    )]
    MissingInput { dim: usize },
    #[error("input row {row} has {got} entries, the model's input is {dim}-D")]
    InputWidth { row: usize, got: usize, dim: usize },
    #[error("input row {row} holds a non-finite number")]
    InputNotFinite { row: usize },
    #[error("input has {got} rows: give 1 (held) or one per step ({steps})")]
    InputRows { got: usize, steps: usize },
    #[error("`input` is only for task-variable models; this one is driven by {0:?}")]
    UnexpectedInput(InputKind),
    #[error("dt must be a positive finite number, got {0}")]
    Dt(f64),
    #[error("steps must be between 1 and {MAX_STEPS}")]
    Steps,
    #[error("at most {MAX_SAMPLES} stochastic samples")]
    Samples,
    #[error("stiffness: {0}")]
    Stiffness(String),
    #[error("noise correlation must be a finite number >= 0, got {0}")]
    NoiseCorrelation(f64),
    #[error("step {step}: {error}")]
    Tick { step: usize, error: ReproducerError },
    #[error(transparent)]
    Reproducer(#[from] ReproducerError),
}

/// How to reproduce.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReproduceSettings {
    pub dt: f64,
    pub steps: usize,
    pub stiffness: Stiffness,
    pub covariance: CovarianceForm,
    /// Stochastic reproductions to draw besides the mean one.
    pub samples: usize,
    pub seed: u64,
    /// Correlation time (s) of the attractor noise of stochastic reproductions.
    pub noise_correlation: f64,
    /// The hand's orientation at the start, for a model with orientation (at rest); the
    /// identity when `None`.
    pub q0: Option<[f64; 4]>,
}

impl ReproduceSettings {
    /// The one check of a reproduction's numbers, before any work: `reproduce` runs it, and so
    /// does [`ReproduceChoices::settings`] so that a service can size the reply from them.
    pub fn check(&self) -> Result<(), ReproduceError> {
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return Err(ReproduceError::Dt(self.dt));
        }
        if self.steps == 0 || self.steps > MAX_STEPS {
            return Err(ReproduceError::Steps);
        }
        if self.samples > MAX_SAMPLES {
            return Err(ReproduceError::Samples);
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        match self.stiffness {
            Stiffness::Constant { kp, kv } if !(positive(kp) && positive(kv)) => {
                return Err(ReproduceError::Stiffness(format!(
                    "kp and kv must be positive finite numbers, got kp = {kp}, kv = {kv}"
                )))
            }
            Stiffness::Variable { kp_min, kp_max }
                if !(positive(kp_min) && positive(kp_max) && kp_min <= kp_max) =>
            {
                return Err(ReproduceError::Stiffness(format!(
                    "needs 0 < kp_min <= kp_max, both finite, got kp_min = {kp_min}, kp_max = {kp_max}"
                )))
            }
            _ => {}
        }
        if !(self.noise_correlation >= 0.0 && self.noise_correlation.is_finite()) {
            return Err(ReproduceError::NoiseCorrelation(self.noise_correlation));
        }
        if let Some(q0) = self.q0 {
            skillspring_proto::quat::unit_quaternion(q0).map_err(ReproduceError::Q0)?;
        }
        Ok(())
    }

    /// pbdlib's recipe for a model: its dt and length, constant gains, moment-matched covariance.
    pub fn for_model(model: &TrainedModel) -> Self {
        ReproduceSettings {
            dt: model.info.dt,
            steps: model.info.steps,
            stiffness: Stiffness::Constant {
                kp: model.info.kp,
                kv: model.info.kv,
            },
            covariance: CovarianceForm::MomentMatched,
            samples: 0,
            seed: 0,
            noise_correlation: 0.1 * model.info.steps as f64 * model.info.dt,
            q0: None,
        }
    }
}

/// Why `stiffness` is not the gains the attractor of a model trained with `trained` was
/// learned for (then the motion drifts from the demos: the attractor of eq. 1 was solved for
/// other gains, docs/method.md, item 7), said so that a user can act on it; `None` when they match.
pub fn stiffness_mismatch(trained: &TrainingSettings, stiffness: Stiffness) -> Option<String> {
    match (trained.variable_stiffness, stiffness) {
        (None, Stiffness::Constant { .. }) => None,
        (Some(r), Stiffness::Variable { kp_min, kp_max })
            if r.kp_min == kp_min && r.kp_max == kp_max =>
        {
            None
        }
        (None, Stiffness::Variable { .. }) => Some(format!(
            "the model's attractor was learned for constant gains (kp = {}): with variable \
             stiffness the motion drifts from the demonstrations; train with variable stiffness \
             (skill train --stiffness variable) to reproduce them with it",
            trained.kp
        )),
        (Some(r), _) => Some(format!(
            "the model's attractor was learned for variable stiffness in [{a}, {b}]: reproduce \
             with that stiffness to follow the demonstrations (skill reproduce --stiffness \
             variable --kp-min {a} --kp-max {b}; the reproducer's --variable-stiffness {a} {b})",
            a = r.kp_min,
            b = r.kp_max
        )),
    }
}

/// What a user may change of [`ReproduceSettings::for_model`] (`skill reproduce`'s flags and
/// the trainer's reproduce query): `None` keeps the model's value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReproduceChoices {
    pub dt: Option<f64>,
    pub steps: Option<usize>,
    /// Variable stiffness (default range `[kp / 2, 2 kp]`), else the model's kp, kv.
    pub variable_stiffness: bool,
    pub kp_min: Option<f64>,
    pub kp_max: Option<f64>,
    pub covariance: CovarianceForm,
    pub samples: usize,
    pub seed: u64,
    pub noise_correlation: Option<f64>,
}

/// A choice that makes no sense.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChoiceError {
    #[error("kp_min/kp_max need variable stiffness")]
    RangeWithoutVariable,
    #[error(transparent)]
    Invalid(#[from] ReproduceError),
}

impl ReproduceChoices {
    /// The settings for `model`; `reproduce` checks dt, steps and samples.
    pub fn settings(&self, model: &TrainedModel) -> Result<ReproduceSettings, ChoiceError> {
        let mut settings = ReproduceSettings::for_model(model);
        if let Some(dt) = self.dt {
            settings.dt = dt;
        }
        if let Some(steps) = self.steps {
            settings.steps = steps;
        }
        if self.variable_stiffness {
            settings.stiffness = Stiffness::Variable {
                kp_min: self.kp_min.unwrap_or(model.info.kp / 2.0),
                kp_max: self.kp_max.unwrap_or(model.info.kp * 2.0),
            };
        } else if self.kp_min.is_some() || self.kp_max.is_some() {
            return Err(ChoiceError::RangeWithoutVariable);
        }
        settings.covariance = self.covariance;
        settings.samples = self.samples;
        settings.seed = self.seed;
        if let Some(c) = self.noise_correlation {
            settings.noise_correlation = c;
        }
        settings.check()?;
        Ok(settings)
    }
}

/// World-frame Gaussians, owned: the means `mu_i` and covariances `Sigma_i`.
pub type WorldComponents = (Vec<DVector<f64>>, Vec<DMatrix<f64>>);

/// The model's components in the world frame at the situation's first step (eq. 3): the
/// Gaussians a plot draws. V-dimensional, input first.
pub fn world_components(
    model: &TrainedModel,
    situation: &Situation,
) -> Result<WorldComponents, ReproduceError> {
    let mut reproducer = Reproducer::new(
        &model.gmm,
        ReproducerOptions::constant(model.info.kp, model.info.kv),
    )?;
    if situation.frames.len() != model.gmm.frames() {
        return Err(ReproduceError::FrameCount {
            got: situation.frames.len(),
            expected: model.gmm.frames(),
            names: model.info.frame_names.join(", "),
        });
    }
    for (j, poses) in situation.frames.iter().enumerate() {
        reproducer.set_frame(j, &poses[0])?;
    }
    let (mu, sigma) = reproducer.world_gaussians()?;
    Ok((mu.to_vec(), sigma.to_vec()))
}

/// Reads a frames file against a model: one entry per frame of the model, constant or one pose
/// per step.
pub fn situation_from_file(
    file: &FramesFile,
    model: &TrainedModel,
    steps: usize,
) -> Result<Situation, ReproduceError> {
    let p = model.gmm.frames();
    let d = model.gmm.out_dim();
    if file.frames.len() != p {
        return Err(ReproduceError::FrameCount {
            got: file.frames.len(),
            expected: p,
            names: model.info.frame_names.join(", "),
        });
    }
    let mut frames = Vec::with_capacity(p);
    for (j, spec) in file.frames.iter().enumerate() {
        let moving = matches!(spec.a, skillspring_proto::FrameMatrix::Moving(_))
            || matches!(spec.b, skillspring_proto::FrameOffset::Moving(_));
        let frame_error = |error| ReproduceError::Frame {
            frame: j,
            name: model.info.frame_names[j].clone(),
            error,
        };
        let poses = frame_poses(spec, d, if moving { steps } else { 1 }).map_err(frame_error)?;
        for pose in &poses {
            pose.inverse_a().map_err(frame_error)?;
        }
        frames.push(poses);
    }
    let input = match (&file.input, model.info.input.kind) {
        (None, InputKind::Task) => {
            return Err(ReproduceError::MissingInput {
                dim: model.info.input.dim,
            })
        }
        (Some(_), kind @ (InputKind::Time | InputKind::Phase)) => {
            return Err(ReproduceError::UnexpectedInput(kind))
        }
        (None, _) => None,
        (Some(rows), InputKind::Task) => {
            if rows.len() != 1 && rows.len() != steps {
                return Err(ReproduceError::InputRows {
                    got: rows.len(),
                    steps,
                });
            }
            let mut out = Vec::with_capacity(rows.len());
            for (row, r) in rows.iter().enumerate() {
                if r.len() != model.info.input.dim {
                    return Err(ReproduceError::InputWidth {
                        row,
                        got: r.len(),
                        dim: model.info.input.dim,
                    });
                }
                if r.iter().any(|v| !v.is_finite()) {
                    return Err(ReproduceError::InputNotFinite { row });
                }
                out.push(DVector::from_column_slice(r));
            }
            Some(out)
        }
    };
    Ok(Situation { frames, input })
}

fn rows(v: &DVector<f64>) -> Vec<f64> {
    v.iter().copied().collect()
}

fn matrix_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|r| m.row(r).iter().copied().collect())
        .collect()
}

/// A smooth stationary process with unit variance in every dimension, `steps` long: white
/// noise convolved with a Gaussian kernel of standard deviation `width` steps (cut at 4 widths)
/// and divided by the kernel's norm. Its step-to-step change has a standard deviation of about
/// `1 / (sqrt(2) width)`. `width` 0 gives white noise.
pub fn smooth_noise(rng: &mut Rng, steps: usize, dims: usize, width: f64) -> Vec<DVector<f64>> {
    let half = (4.0 * width).ceil() as usize;
    let kernel: Vec<f64> = (0..=2 * half)
        .map(|k| {
            let x = k as f64 - half as f64;
            if width > 0.0 {
                (-0.5 * (x / width).powi(2)).exp()
            } else {
                1.0
            }
        })
        .collect();
    let norm = kernel.iter().map(|w| w * w).sum::<f64>().sqrt();
    let white: Vec<Vec<f64>> = (0..steps + 2 * half)
        .map(|_| (0..dims).map(|_| rng.normal()).collect())
        .collect();
    (0..steps)
        .map(|n| {
            DVector::from_fn(dims, |r, _| {
                kernel
                    .iter()
                    .enumerate()
                    .map(|(k, w)| w * white[n + k][r])
                    .sum::<f64>()
                    / norm
            })
        })
        .collect()
}

/// One stochastic reproduction being integrated alongside the mean one.
struct Sample {
    /// z_n for every step.
    noise: Vec<DVector<f64>>,
    offset: DVector<f64>,
    attractor: DVector<f64>,
    ddx: DVector<f64>,
    x: Vec<f64>,
    dx: Vec<f64>,
    path: SampledPath,
}

impl Sample {
    /// `settings.samples` samples at `x0`, at rest, each with its smoothed noise.
    fn draw(settings: &ReproduceSettings, x0: &[f64]) -> Vec<Sample> {
        let d = x0.len();
        let mut rng = Rng::seed(settings.seed);
        let width = settings.noise_correlation / settings.dt;
        (0..settings.samples)
            .map(|_| Sample {
                noise: smooth_noise(&mut rng, settings.steps, d, width),
                offset: DVector::zeros(d),
                attractor: DVector::zeros(d),
                ddx: DVector::zeros(d),
                x: x0.to_vec(),
                dx: vec![0.0; d],
                path: SampledPath {
                    attractor: vec![],
                    x: vec![],
                },
            })
            .collect()
    }

    /// Step `n`: the attractor `y_hat_n + L_n z_n` drives this sample's own state.
    fn step(&mut self, n: usize, c: &Command, chol: &DMatrix<f64>, dt: f64) {
        self.offset.gemv(1.0, chol, &self.noise[n], 0.0);
        self.attractor.copy_from(&c.attractor);
        self.attractor += &self.offset;
        acceleration(
            &c.kp,
            &c.kv,
            &self.attractor,
            &self.x,
            &self.dx,
            &mut self.ddx,
        );
        integrate(&mut self.x, &mut self.dx, &self.ddx, dt);
        self.path.attractor.push(rows(&self.attractor));
        self.path.x.push(self.x.clone());
    }
}

/// Reproduces `model` in `situation` from `x0` at rest: at step n = 1..steps the input is
/// [`input_at`] time `t_n = n dt` (its phase, or row n of the task variables, clamped), the
/// reproducer gives y_hat and eq. (1)'s acceleration from the state before the step
/// (`x_{n-1}`, `dx_{n-1}`), then `dx += ddx dt; x += dx dt` (pbdlib's recipe), and row n of the
/// file pairs `t_n` and that command with the state it produced, `x_n` (the input-timing
/// convention of [`crate::input`], which the real-time loop keeps too).
///
/// Each stochastic sample draws the attractor as `y_hat_n + L_n z_n`, `L_n L_n^T = Sigma_hat_n`,
/// with `z` white noise smoothed by a Gaussian kernel of width `noise_correlation` and scaled
/// back to unit variance (see [`smooth_noise`]): the motion keeps the demonstrations'
/// variability and stays smooth.
pub fn reproduce(
    model: &TrainedModel,
    situation: &Situation,
    x0: &[f64],
    settings: &ReproduceSettings,
) -> Result<ReproFile, ReproduceError> {
    reproduce_with_relevance_axes(model, situation, x0, settings).map(|r| r.file)
}

/// A reproduction and the relevance of every frame per world axis (docs/method.md, item 8b), which
/// `skill reproduce` writes as `relevance_axes` beside the file's other fields.
#[derive(Debug, Clone, PartialEq)]
pub struct Reproduction {
    pub file: ReproFile,
    /// `relevance_axes[n][j][d]`: r_jd at step n (N x P x D); over j it sums to 1.
    pub relevance_axes: Vec<Rows>,
}

/// [`reproduce`], keeping the relevance per axis of every step too.
pub fn reproduce_with_relevance_axes(
    model: &TrainedModel,
    situation: &Situation,
    x0: &[f64],
    settings: &ReproduceSettings,
) -> Result<Reproduction, ReproduceError> {
    check_reproduction(model, situation, x0, settings)?;
    let d = model.gmm.out_dim();
    let options = ReproducerOptions {
        stiffness: settings.stiffness,
        covariance: settings.covariance,
        gmr_reg: GMR_REG,
        relevance: true,
    };
    let mut reproducer = Reproducer::new(&model.gmm, options)?;
    let mut x = x0.to_vec();
    let mut dx = vec![0.0; d];
    let mut out = empty_reproduction(settings.stiffness);
    let mut hand = reproducer.has_orientation().then(|| {
        out.q_attractor = Some(vec![]);
        out.q_cov = Some(vec![]);
        out.q = Some(vec![]);
        out.omega = Some(vec![]);
        out.q_relevance = Some(vec![]);
        let q0 = settings.q0.and_then(skillspring_proto::quat::normalised);
        (q0.unwrap_or(skillspring_proto::quat::IDENTITY), [0.0; 3])
    });
    let mut relevance_axes = Vec::with_capacity(settings.steps);
    let mut samples = Sample::draw(settings, x0);
    let mut chol = DMatrix::zeros(d, d);
    let mut u = vec![0.0; model.gmm.input_dim];
    for n in 0..settings.steps {
        let tick = |error| ReproduceError::Tick { step: n, error };
        // 0-based here: the command at t_{n+1} = (n+1) dt moves the state at n dt to (n+1) dt.
        let t = (n + 1) as f64 * settings.dt;
        for (j, poses) in situation.frames.iter().enumerate() {
            let pose = &poses[if poses.len() == 1 { 0 } else { n }];
            // Only moving frames need the product redone at every step.
            if n == 0 || poses.len() > 1 {
                reproducer.set_frame(j, pose).map_err(tick)?;
            }
        }
        input_at(
            &model.info.input,
            t,
            task_input(model, situation, n)?,
            &mut u,
        );
        let c = match hand {
            Some((q, omega)) => reproducer.tick_oriented(&u, &x, &dx, q, omega),
            None => reproducer.tick(&u, &x, &dx),
        }
        .map_err(tick)?;
        integrate(&mut x, &mut dx, &c.ddx, settings.dt);
        if !samples.is_empty() {
            cholesky_into(&c.attractor_cov, &mut chol).map_err(|source| {
                tick(ReproducerError::DegenerateProduct {
                    component: 0,
                    source,
                })
            })?;
        }
        for s in &mut samples {
            s.step(n, c, &chol, settings.dt);
        }
        out.t.push(t);
        out.input.push(u.clone());
        record(&mut out, c, &x, &dx);
        relevance_axes.push(matrix_rows(&c.relevance_axes));
        if let (Some((q, omega)), Some(o)) = (&mut hand, reproducer.orientation_command()) {
            orientation::integrate(q, omega, o.angular_acceleration, settings.dt);
            record_orientation(&mut out, o, *q, *omega);
        }
    }
    out.samples = samples.into_iter().map(|s| s.path).collect();
    Ok(Reproduction {
        file: out,
        relevance_axes,
    })
}

/// The start state, the settings and the frames fit the model.
fn check_reproduction(
    model: &TrainedModel,
    situation: &Situation,
    x0: &[f64],
    settings: &ReproduceSettings,
) -> Result<(), ReproduceError> {
    let (d, p) = (model.gmm.out_dim(), model.gmm.frames());
    if x0.len() != d {
        return Err(ReproduceError::X0 {
            got: x0.len(),
            expected: d,
        });
    }
    if x0.iter().any(|v| !v.is_finite()) {
        return Err(ReproduceError::X0NotFinite);
    }
    settings.check()?;
    if situation.frames.len() != p {
        return Err(ReproduceError::FrameCount {
            got: situation.frames.len(),
            expected: p,
            names: model.info.frame_names.join(", "),
        });
    }
    Ok(())
}

/// The task input at step `n` (empty for time and phase inputs, which come from the clock).
fn task_input<'s>(
    model: &TrainedModel,
    situation: &'s Situation,
    n: usize,
) -> Result<&'s [f64], ReproduceError> {
    match (model.info.input.kind, &situation.input) {
        (InputKind::Task, Some(rows)) => Ok(rows[if rows.len() == 1 { 0 } else { n }].as_slice()),
        (InputKind::Task, None) => Err(ReproduceError::MissingInput {
            dim: model.info.input.dim,
        }),
        _ => Ok(&[]),
    }
}

/// A reproduction with no steps yet.
fn empty_reproduction(stiffness: Stiffness) -> ReproFile {
    ReproFile {
        q_relevance: None,
        q_attractor: None,
        q_cov: None,
        q: None,
        omega: None,
        t: vec![],
        input: vec![],
        attractor: vec![],
        attractor_cov: vec![],
        x: vec![],
        dx: vec![],
        ddx: vec![],
        relevance: vec![],
        activations: vec![],
        stiffness_mode: match stiffness {
            Stiffness::Constant { .. } => "constant".into(),
            Stiffness::Variable { .. } => "variable".into(),
        },
        stiffness: match stiffness {
            Stiffness::Constant { .. } => None,
            Stiffness::Variable { .. } => Some(vec![]),
        },
        samples: vec![],
    }
}

/// Appends one step's orientation command and the orientation it led to.
fn record_orientation(out: &mut ReproFile, o: &OrientationCommand, q: [f64; 4], omega: [f64; 3]) {
    let push = |rows: &mut Option<Rows>, v: &[f64]| {
        if let Some(rows) = rows {
            rows.push(v.to_vec());
        }
    };
    push(&mut out.q_attractor, &o.attractor);
    push(&mut out.q, &q);
    push(&mut out.omega, &omega);
    push(&mut out.q_relevance, o.relevance.as_slice());
    if let Some(cov) = &mut out.q_cov {
        cov.push(matrix_rows(&o.cov));
    }
}

/// Appends one step's command and the state it led to.
fn record(out: &mut ReproFile, c: &Command, x: &[f64], dx: &[f64]) {
    out.attractor.push(rows(&c.attractor));
    out.attractor_cov.push(matrix_rows(&c.attractor_cov));
    out.x.push(x.to_vec());
    out.dx.push(dx.to_vec());
    out.ddx.push(rows(&c.ddx));
    out.relevance.push(rows(&c.relevance));
    out.activations.push(rows(&c.activations));
    if let Some(k) = out.stiffness.as_mut() {
        k.push(matrix_rows(&c.kp));
    }
}
