//! The file forms of docs/formats.md. Matrices are nested arrays, row-major (`A[r][c]`); unknown keys
//! are rejected so that typos do not pass silently.

use serde::{Deserialize, Serialize};

/// A row-major matrix as it appears in the files: `m[row][col]`.
pub type Rows = Vec<Vec<f64>>;

/// `*.demos.json`: demonstrations of one skill, with the candidate frames of each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemosFile {
    /// Sampling period (s); the default time stamps are `t_n = n * dt`, n = 1..N.
    pub dt: f64,
    /// Names of the candidate frames, in the order every demo lists them.
    pub frames: Vec<String>,
    pub demos: Vec<Demo>,
}

/// One demonstration: N samples of a D-dimensional end-effector position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Demo {
    /// Time stamps (N); default `n * dt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<Vec<f64>>,
    /// Positions, N x D.
    pub x: Rows,
    /// Velocities, N x D; derived from `x` when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dx: Option<Rows>,
    /// Accelerations, N x D; derived from `x` (or `dx`) when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ddx: Option<Rows>,
    /// Task variables driving the skill (N x U), for `input = "task"` (e.g. an object position).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input: Option<Rows>,
    /// The hand's orientation, N x 4 unit quaternions `x, y, z, w` (signs may flip between
    /// samples: q and −q are one rotation). All demos of a skill carry it or none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Rows>,
    /// One entry per name in the file's `frames`.
    pub frames: Vec<FrameSpec>,
}

/// A candidate frame: `world = A * local + b`, constant over the demo or given per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameSpec {
    #[serde(rename = "A")]
    pub a: FrameMatrix,
    pub b: FrameOffset,
}

/// `A` of a frame: D x D when constant, N x D x D when it moves.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum FrameMatrix {
    Constant(Rows),
    Moving(Vec<Rows>),
}

/// `b` of a frame: D when constant, N x D when it moves.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum FrameOffset {
    Constant(Vec<f64>),
    Moving(Rows),
}

// Deserialised through untagged helpers, but with an error that says what is expected instead
// of serde's "data did not match any variant".
impl<'de> Deserialize<'de> for FrameMatrix {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Constant(Rows),
            Moving(Vec<Rows>),
        }
        match Either::deserialize(d) {
            Ok(Either::Constant(a)) => Ok(FrameMatrix::Constant(a)),
            Ok(Either::Moving(a)) => Ok(FrameMatrix::Moving(a)),
            Err(_) => Err(serde::de::Error::custom(
                "`A` must be a D x D matrix (a constant frame) or N x D x D (one per sample), as nested arrays of numbers",
            )),
        }
    }
}

impl<'de> Deserialize<'de> for FrameOffset {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Constant(Vec<f64>),
            Moving(Rows),
        }
        match Either::deserialize(d) {
            Ok(Either::Constant(b)) => Ok(FrameOffset::Constant(b)),
            Ok(Either::Moving(b)) => Ok(FrameOffset::Moving(b)),
            Err(_) => Err(serde::de::Error::custom(
                "`b` must be D numbers (a constant frame) or N x D (one per sample)",
            )),
        }
    }
}

/// `*.frames.json`: a situation to reproduce in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesFile {
    /// One per candidate frame of the model, in the model's order; constant, or one pose per step.
    pub frames: Vec<FrameSpec>,
    /// For task-variable skills: the input per step (steps x U), or one row held for every step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input: Option<Rows>,
}

/// What drives the regression (the `u` of `xi = [u; y]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// Time stamps `t`.
    #[default]
    Time,
    /// The decaying phase of DMP: `tau ds/dt = -alpha s`, s(0) = 1.
    Phase,
    /// Task variables given with every sample (`Demo::input`), e.g. an object position.
    Task,
}

/// How EM is initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InitKind {
    /// pbdlib's `init_tensorGMM_timeBased`: K equal bins of the (first) input.
    #[default]
    Time,
    /// k-means++ seeding (seeded, deterministic) then Lloyd iterations.
    Kmeans,
    /// pbdlib's `init_GMM_kbins`: every demo cut into K equal runs of samples.
    Kbins,
}

/// Training settings, with the pbdlib-compatible defaults of docs/formats.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSettings {
    /// K, the number of Gaussians.
    pub components: usize,
    #[serde(default = "default_kp")]
    pub kp: f64,
    /// Damping; `None` (null) means `sqrt(2 kp)`. Always written: the wire codec is not
    /// self-describing, so no field may be skipped.
    #[serde(default)]
    pub kv: Option<f64>,
    #[serde(default)]
    pub input: InputKind,
    #[serde(default)]
    pub init: InitKind,
    /// Added to every covariance in the M-step.
    #[serde(default = "default_reg")]
    pub reg: f64,
    /// Added to every covariance of the initial model.
    #[serde(default = "default_init_reg")]
    pub init_reg: f64,
    /// Stop when the mean log-likelihood improves by less than this.
    #[serde(default = "default_tol")]
    pub tol: f64,
    #[serde(default = "default_min_iter")]
    pub min_iter: usize,
    #[serde(default = "default_max_iter")]
    pub max_iter: usize,
    /// Seed of the k-means++ initialisation.
    #[serde(default)]
    pub seed: u64,
    /// `alpha` of the phase system (`input = "phase"`); `tau` is the mean demo duration.
    #[serde(default = "default_phase_alpha")]
    pub phase_alpha: f64,
    /// Window (s) of the local polynomial fit that smooths positions and derives velocities and
    /// accelerations where a demo does not give them; `None` (null): pbdlib's forward
    /// differences, unsmoothed. Defaulted so that model files written before it still load;
    /// always written, as `kv`.
    #[serde(default)]
    pub smooth: Option<f64>,
    /// Learn the attractor for variable stiffness in this range, the gains a reproduction with
    /// variable stiffness and the same range drives it with (docs/method.md, item 7), so that it
    /// follows the demos; `None` (null): for the constant `kp`, `kv` (pbdlib's). Defaulted so
    /// that model files written before it still load; always written, as `kv`.
    #[serde(default)]
    pub variable_stiffness: Option<KpRange>,
}

/// The range `[kp_min, kp_max]` the eigenvalues of variable stiffness K^P are mapped onto.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KpRange {
    pub kp_min: f64,
    pub kp_max: f64,
}

// The training defaults of docs/formats.md (pbdlib's): the one place they are written. The CLI's
// flags take them from here; `proto/golden/defaults.json` carries them to the Python client's
// test.
pub const DEFAULT_KP: f64 = 100.0;
pub const DEFAULT_REG: f64 = 1e-8;
pub const DEFAULT_INIT_REG: f64 = 1e-4;
pub const DEFAULT_TOL: f64 = 1e-5;
pub const DEFAULT_MIN_ITER: usize = 5;
pub const DEFAULT_MAX_ITER: usize = 100;

/// A plan whose first attractor is further from `x0` than this share of how far its motion
/// goes from `x0` is warned about (`skill reproduce`, the Python client's `reproduce`): the
/// motion starts with a pull away from where the robot is, as a poor model or a start unlike
/// the demos' give. Carried to the Python client by `proto/golden/defaults.json`.
pub const FAR_START_SHARE: f64 = 0.25;

pub fn default_kp() -> f64 {
    DEFAULT_KP
}
pub fn default_reg() -> f64 {
    DEFAULT_REG
}
pub fn default_init_reg() -> f64 {
    DEFAULT_INIT_REG
}
pub fn default_tol() -> f64 {
    DEFAULT_TOL
}
pub fn default_min_iter() -> usize {
    DEFAULT_MIN_ITER
}
pub fn default_max_iter() -> usize {
    DEFAULT_MAX_ITER
}
/// s(tau) = exp(-alpha) = 0.01: the phase has decayed to 1% at the end of a demo.
pub fn default_phase_alpha() -> f64 {
    100f64.ln()
}

impl TrainingSettings {
    /// The defaults of docs/formats.md for K components.
    pub fn with_components(components: usize) -> Self {
        TrainingSettings {
            components,
            kp: default_kp(),
            kv: None,
            input: InputKind::default(),
            init: InitKind::default(),
            reg: default_reg(),
            init_reg: default_init_reg(),
            tol: default_tol(),
            min_iter: default_min_iter(),
            max_iter: default_max_iter(),
            seed: 0,
            phase_alpha: default_phase_alpha(),
            smooth: None,
            variable_stiffness: None,
        }
    }

    /// The damping gain in force: `kv`, or `sqrt(2 kp)` when unset.
    pub fn kv_or_default(&self) -> f64 {
        self.kv.unwrap_or_else(|| (2.0 * self.kp).sqrt())
    }
}

/// How the driving input of a model is computed from time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    pub kind: InputKind,
    /// U, the dimension of the input (1 for time and phase).
    pub dim: usize,
    /// Phase system `tau ds/dt = -alpha s` (unused for other kinds).
    #[serde(default = "default_phase_alpha")]
    pub phase_alpha: f64,
    #[serde(default = "default_phase_tau")]
    pub phase_tau: f64,
    /// Smallest and largest input seen in training, per input dimension: reproduction clamps
    /// the input into this range, so a motion longer than the demonstrations holds its final
    /// attractor instead of extrapolating the last component's regression. Empty: no clamp.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub min: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub max: Vec<f64>,
}

fn default_phase_tau() -> f64 {
    1.0
}

/// `*.model.json`: a TP-GMM over `[input; attractor]`, and what the model is besides it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// pi_i (K).
    pub priors: Vec<f64>,
    /// Z^mu_ij (K x P x (U+D)).
    pub mu: Vec<Vec<Vec<f64>>>,
    /// Z^Sigma_ij (K x P x (U+D) x (U+D)); with orientation (U+D+3) x (U+D+3), the last three
    /// coordinates in the tangent space at `mu_q[i][j]`.
    pub sigma: Vec<Vec<Rows>>,
    /// The orientation means (K x P unit quaternions `x, y, z, w`), for a skill learnt with
    /// orientation (docs/method.md, item 12); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mu_q: Option<Vec<Vec<[f64; 4]>>>,
    /// Written as keys of their own beside `priors`, `mu` and `sigma` (docs/formats.md).
    #[serde(flatten)]
    pub info: ModelInfo,
}

/// What a trained model is besides its Gaussians: its frames, gains and input, the timing of
/// its demonstrations, how EM went and the settings it was trained with. One home for the
/// model file and the model crate's `TrainedModel`, which holds it beside its `TpGmm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// Candidate frame names (P); `frames` in the file (docs/formats.md), `frame_names` everywhere
    /// else.
    #[serde(rename = "frames")]
    pub frame_names: Vec<String>,
    pub kp: f64,
    pub kv: f64,
    pub input: InputSpec,
    /// Sampling period of the demonstrations.
    pub dt: f64,
    /// Samples in the longest demonstration: the default reproduction length.
    pub steps: usize,
    /// Mean log-likelihood per datapoint at the last EM iteration, as pbdlib reports it: computed
    /// by that iteration's E-step, so it scores the parameters *before* the last M-step (one
    /// iteration old), not the `priors`, `mu`, `sigma` written with it.
    pub log_likelihood: f64,
    pub iterations: usize,
    /// Mean log-likelihood at every EM iteration.
    #[serde(default)]
    pub log_likelihood_history: Vec<f64>,
    pub settings: TrainingSettings,
}

/// `*.repro.json`: one reproduction of a model in a situation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReproFile {
    /// Time of each step (N).
    pub t: Vec<f64>,
    /// The driving input at each step (N x U): t, the phase s, or the task variables.
    pub input: Rows,
    /// y_hat (N x D).
    pub attractor: Rows,
    /// Its covariance (N x D x D).
    pub attractor_cov: Vec<Rows>,
    pub x: Rows,
    pub dx: Rows,
    pub ddx: Rows,
    /// Importance of each frame (N x P), summing to 1 at every step.
    pub relevance: Rows,
    /// GMR activation weights h_i (N x K), summing to 1 at every step.
    #[serde(default)]
    pub activations: Rows,
    /// "constant" or "variable".
    pub stiffness_mode: String,
    /// K^P at every step (N x D x D); only with variable stiffness.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stiffness: Option<Vec<Rows>>,
    /// Stochastic reproductions (attractor path sampled with temporal smoothness).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<SampledPath>,
    /// With orientation: the GMR orientation q̂ (N x 4 quaternions `x, y, z, w`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_attractor: Option<Rows>,
    /// Its covariance in the tangent space at q̂ (N x 3 x 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_cov: Option<Vec<Rows>>,
    /// The integrated orientation (N x 4) and angular velocity ω (N x 3, world frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Rows>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<Rows>,
    /// The relevance of each frame for the orientation (N x P, summing to 1 at every step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_relevance: Option<Rows>,
}

/// One stochastic reproduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampledPath {
    pub attractor: Rows,
    pub x: Rows,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_and_moving_frames_parse() {
        let constant: FrameSpec =
            serde_json::from_str(r#"{"A": [[1, 0], [0, 1]], "b": [0.5, 1]}"#).unwrap();
        assert!(matches!(constant.a, FrameMatrix::Constant(ref a) if a.len() == 2));
        assert!(matches!(constant.b, FrameOffset::Constant(ref b) if b == &[0.5, 1.0]));
        let moving: FrameSpec = serde_json::from_str(
            r#"{"A": [[[1, 0], [0, 1]], [[2, 0], [0, 2]]], "b": [[0, 0], [1, 1]]}"#,
        )
        .unwrap();
        assert!(matches!(moving.a, FrameMatrix::Moving(ref a) if a.len() == 2));
        assert!(matches!(moving.b, FrameOffset::Moving(ref b) if b.len() == 2));
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = serde_json::from_str::<FramesFile>(r#"{"frames": [], "frame": []}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field `frame`"), "{err}");
    }

    #[test]
    fn settings_defaults_are_pbdlibs() {
        let s: TrainingSettings = serde_json::from_str(r#"{"components": 3}"#).unwrap();
        assert_eq!(s, TrainingSettings::with_components(3));
        assert_eq!(s.kv_or_default(), 200f64.sqrt());
        assert_eq!(
            (s.reg, s.init_reg, s.tol, s.min_iter, s.max_iter),
            (1e-8, 1e-4, 1e-5, 5, 100)
        );
        assert_eq!(
            s.smooth, None,
            "smoothing is off by default (pbdlib's estimator)"
        );
    }

    #[test]
    fn smooth_is_always_written_and_read_back() {
        let mut s = TrainingSettings::with_components(2);
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains(r#""smooth":null"#), "{text}");
        s.smooth = Some(0.15);
        let back: TrainingSettings =
            serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back.smooth, Some(0.15));
    }
}
