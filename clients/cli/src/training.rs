//! The EM settings flags shared by `skill train` (here and on the trainer) and `skill select`.

use clap::{Args, ValueEnum};
use skillspring_proto::{
    InitKind, InputKind, KpRange, TrainingSettings, DEFAULT_INIT_REG, DEFAULT_KP, DEFAULT_MAX_ITER,
    DEFAULT_MIN_ITER, DEFAULT_REG, DEFAULT_TOL,
};

use crate::error::CliError;

#[derive(Args, Clone)]
pub struct TrainingArgs {
    /// Stiffness used to turn demonstrations into attractor samples.
    #[arg(long, default_value_t = DEFAULT_KP)]
    kp: f64,
    /// Damping; default sqrt(2 kp).
    #[arg(long)]
    kv: Option<f64>,
    /// What drives the skill: time, the decaying phase s, or task variables in the demos.
    #[arg(long, value_enum, default_value_t = InputArg::Time)]
    input: InputArg,
    /// EM start: equal time bins (pbdlib's timeBased), seeded k-means++, or every demo cut
    /// into K equal runs of samples (pbdlib's kbins).
    #[arg(long, value_enum, default_value_t = InitArg::Time)]
    init: InitArg,
    /// Added to every covariance in the M-step.
    #[arg(long, default_value_t = DEFAULT_REG)]
    reg: f64,
    /// Added to every covariance of the initial model.
    #[arg(long, default_value_t = DEFAULT_INIT_REG)]
    init_reg: f64,
    /// Stop when the mean log-likelihood gains less than this.
    #[arg(long, default_value_t = DEFAULT_TOL)]
    tol: f64,
    #[arg(long, default_value_t = DEFAULT_MIN_ITER)]
    min_iter: usize,
    #[arg(long, default_value_t = DEFAULT_MAX_ITER)]
    max_iter: usize,
    /// Seed of the k-means++ start.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// alpha of the phase system tau ds/dt = -alpha s (default ln 100: s = 0.01 at the end).
    #[arg(long)]
    phase_alpha: Option<f64>,
    /// Smooth noisy demonstrations: derive missing velocities and accelerations (and smoothed
    /// positions) from a local quadratic fit over a window of SECONDS (e.g. 0.15). Off by
    /// default: pbdlib's forward differences. dx/ddx given in the demos are kept as given.
    #[arg(long, value_name = "SECONDS")]
    smooth: Option<f64>,
    /// The gains the attractor is learned for: constant (kp, kv; pbdlib's) or the variable
    /// stiffness that `skill reproduce --stiffness variable` with the same range drives it with,
    /// so that such a reproduction follows the demos (several EM fits: slower).
    #[arg(long, value_enum, default_value_t = StiffnessArg::Constant)]
    stiffness: StiffnessArg,
    #[command(flatten)]
    range: KpRangeArgs,
}

/// The range of variable stiffness (`skill train` and `skill reproduce`).
#[derive(Args, Clone)]
pub struct KpRangeArgs {
    /// Variable stiffness range, lower bound (default kp / 2).
    #[arg(long)]
    pub kp_min: Option<f64>,
    /// Variable stiffness range, upper bound (default 2 kp).
    #[arg(long)]
    pub kp_max: Option<f64>,
}

/// A range given with constant stiffness.
pub const RANGE_WITHOUT_VARIABLE: &str = "--kp-min/--kp-max need --stiffness variable";

/// Constant gains or stiffness from the attractor's variability (docs/method.md, item 7), for
/// training and reproduction alike.
#[derive(Clone, Copy, ValueEnum, PartialEq)]
pub enum StiffnessArg {
    Constant,
    Variable,
}

#[derive(Clone, Copy, ValueEnum)]
enum InputArg {
    Time,
    Phase,
    Task,
}

#[derive(Clone, Copy, ValueEnum)]
enum InitArg {
    Time,
    Kmeans,
    Kbins,
}

impl TrainingArgs {
    /// The training settings of these flags with K = `components`; a usage error for a
    /// stiffness range without variable stiffness (the numbers are checked where trained).
    pub fn settings(&self, components: usize) -> Result<TrainingSettings, CliError> {
        let mut s = TrainingSettings::with_components(components);
        s.kp = self.kp;
        s.kv = self.kv;
        s.input = match self.input {
            InputArg::Time => InputKind::Time,
            InputArg::Phase => InputKind::Phase,
            InputArg::Task => InputKind::Task,
        };
        s.init = match self.init {
            InitArg::Time => InitKind::Time,
            InitArg::Kmeans => InitKind::Kmeans,
            InitArg::Kbins => InitKind::Kbins,
        };
        s.reg = self.reg;
        s.init_reg = self.init_reg;
        s.tol = self.tol;
        s.min_iter = self.min_iter;
        s.max_iter = self.max_iter;
        s.seed = self.seed;
        if let Some(a) = self.phase_alpha {
            s.phase_alpha = a;
        }
        s.smooth = self.smooth;
        let KpRangeArgs { kp_min, kp_max } = self.range;
        s.variable_stiffness = match self.stiffness {
            StiffnessArg::Variable => Some(KpRange {
                kp_min: kp_min.unwrap_or(self.kp / 2.0),
                kp_max: kp_max.unwrap_or(self.kp * 2.0),
            }),
            StiffnessArg::Constant if kp_min.is_some() || kp_max.is_some() => {
                return Err(CliError::Usage(RANGE_WITHOUT_VARIABLE.into()))
            }
            StiffnessArg::Constant => None,
        };
        Ok(s)
    }
}
