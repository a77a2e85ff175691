//! From a demos file and settings to a trained model: check, transform, initialise, EM; and
//! the warning when derivative noise dominates the attractor samples ([`noise_warning`]).

use std::ops::ControlFlow;

use skillspring_proto::{quat, DemosFile, InputSpec, ModelInfo, TrainingSettings};

use crate::demos::{
    check_demos_smoothed, CheckedDemos, DemosError, DerivativeNoise, Preparation, SampleGains,
    TrainingData, NOISE_RATIO_LIMIT,
};
use crate::em::{fit_with_threads, init, threads_for, EmError, EmFit, EmParams, EmProgress};
use crate::gmm::TpGmm;
use crate::model::TrainedModel;
use crate::orientation::{self, OrientedData, Recipe};
use crate::realtime::{Reproducer, ReproducerError, ReproducerOptions};
use crate::settings::{check, SettingsError, ValidSettings};
use crate::stiffness::Stiffness;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    #[error("settings: {0}")]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Demos(#[from] DemosError),
    #[error("EM: {0}")]
    Em(#[from] EmError),
    /// The gains of variable stiffness could not be computed from a model (a degenerate one).
    #[error("variable stiffness: {0}")]
    Stiffness(#[from] ReproducerError),
}

/// Bytes one training takes besides the demos: the data projected into every frame (eq. 4),
/// held by the training data and again by EM's workspace, and EM's per-sample work per
/// component (log-joint and responsibilities) plus three per-sample sums. `samples` is over
/// all demos, `dim` is V (input and output). `None` when the product overflows.
pub fn training_bytes(
    samples: usize,
    frames: usize,
    dim: usize,
    components: usize,
) -> Option<usize> {
    let projected = frames.checked_mul(dim)?.checked_mul(2)?;
    let per_sample = projected
        .checked_add(components.checked_mul(2)?)?
        .checked_add(3)?;
    samples
        .checked_mul(per_sample)?
        .checked_mul(std::mem::size_of::<f64>())
}

/// Demonstrations checked and projected, ready for EM.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub demos: CheckedDemos,
    pub data: TrainingData,
    /// `q[j][n]` (docs/method.md, item 12), when the demos carry orientation.
    pub q: Option<Vec<Vec<[f64; 4]>>>,
    pub settings: ValidSettings,
}

/// Checks settings and demos, and builds the training data (eq. 1 then eq. 4's projection).
pub fn prepare(file: &DemosFile, settings: &TrainingSettings) -> Result<Prepared, TrainError> {
    let settings = check(settings)?;
    let demos = check_demos_smoothed(file, settings.input(), settings.smooth())?;
    let data = demos.training_data(&preparation(&settings))?;
    let q = demos.local_orientations();
    Ok(Prepared {
        demos,
        data,
        q,
        settings,
    })
}

fn preparation(s: &ValidSettings) -> Preparation {
    Preparation {
        kp: s.kp(),
        kv: s.kv(),
        input: s.input(),
        phase_alpha: s.phase_alpha(),
    }
}

/// Fits after the first one with variable stiffness: each recomputes the attractor samples for
/// the gains the previous model gives and refits from it (see [`fit_prepared`]). Measured on
/// the synthetic reach (`tests/variable_stiffness.rs`, largest distance to each demo): a lone
/// demo 5.0-10.8 mm after one refit, 2.8-7.2 after three, 3.0-8.2 after six; six demos within
/// 4 mm of each other after one, three and six. The iteration settles to the time stepping's
/// few millimetres, not further; three was the best of these.
pub const STIFFNESS_REFITS: usize = 3;

/// Initialisation and EM on prepared data (what `skill bench` times).
///
/// With variable stiffness the attractor of eq. (1) depends on the gains and the gains on the
/// model (docs/method.md, item 7: K^P from the GMR covariance in the situation), so the fit is a
/// fixed-point iteration: fit for the constant gains, then [`STIFFNESS_REFITS`] times take the
/// gains the model gives at every sample of every demo in that demo's own frames, solve eq. (1)
/// for `y = x + (K^P)^-1 (ddx + K^V dx)` and refit EM from the model before. The model is then
/// one whose reproduction with those gains follows the demos, as the constant one does with kp.
pub fn fit_prepared(
    prepared: &Prepared,
    progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, TrainError> {
    let d = &prepared.data;
    let threads = threads_for(d.samples(), prepared.settings.components(), d.local.len());
    fit_prepared_with_threads(prepared, threads, progress)
}

/// [`fit_prepared`] with the position's EM on `threads` threads (the same model with any; the
/// orientation's EM runs on one): what `skill bench --threads` times.
pub fn fit_prepared_with_threads(
    prepared: &Prepared,
    threads: usize,
    mut progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, TrainError> {
    let s = &prepared.settings;
    let params = EmParams {
        reg: s.reg(),
        tol: s.tol(),
        min_iter: s.min_iter(),
        max_iter: s.max_iter(),
    };
    // With orientation EM fits the position and the orientation together; only the position's
    // attractor depends on the gains, which come from the position's marginal.
    let mut fit_data = |data: &TrainingData, init: TpGmm| -> Result<EmFit, TrainError> {
        Ok(match &prepared.q {
            Some(q) => {
                let data = OrientedData { data, q };
                orientation::fit(&data, init, &params, &Recipe::DEFAULT, &mut progress)?
            }
            None => fit_with_threads(data, init, &params, threads, &mut progress)?,
        })
    };
    let (k, reg, seed) = (s.components(), s.init_reg(), s.seed());
    let init = match &prepared.q {
        Some(q) => {
            let data = OrientedData {
                data: &prepared.data,
                q,
            };
            orientation::init(&data, s.init(), k, quat::IDENTITY, reg, seed)?
        }
        None => init(&prepared.data, s.init(), k, reg, seed)?,
    };
    let mut fitted = fit_data(&prepared.data, init)?;
    let Some(range) = s.variable_stiffness() else {
        return Ok(fitted);
    };
    let stiffness = Stiffness::Variable {
        kp_min: range.kp_min,
        kp_max: range.kp_max,
    };
    let prep = preparation(s);
    for _ in 0..STIFFNESS_REFITS {
        let position = fitted.gmm.euclidean();
        let gains = demo_gains(&position, &prepared.demos, &prep, stiffness)?;
        let data = prepared
            .demos
            .training_data_for_gains(&prep, Some(&gains))?;
        fitted = fit_data(&data, fitted.gmm)?;
    }
    Ok(fitted)
}

/// The gains (K^P, K^V) a reproducer of `gmm` with `stiffness` uses for every sample of every
/// demo, in that demo's frames: the real-time tick's own (the gains do not depend on the
/// state, so the demo's x, dx stand in).
pub fn demo_gains(
    gmm: &TpGmm,
    demos: &CheckedDemos,
    prep: &Preparation,
    stiffness: Stiffness,
) -> Result<Vec<Vec<SampleGains>>, TrainError> {
    // The covariance form and regularisation of `skill reproduce`'s and the reproducer's
    // defaults; no relevance (unused here).
    let options = ReproducerOptions {
        stiffness,
        relevance: false,
        ..ReproducerOptions::constant(1.0, 1.0)
    };
    let mut reproducer = Reproducer::new(gmm, options)?;
    let mut all = Vec::with_capacity(demos.demos.len());
    for demo in &demos.demos {
        let inputs = demos.inputs(demo, prep);
        let mut gains = Vec::with_capacity(demo.t.len());
        for n in 0..demo.t.len() {
            for (j, poses) in demo.frames.iter().enumerate() {
                if n == 0 || poses[n] != poses[n - 1] {
                    reproducer.set_frame(j, &poses[n])?;
                }
            }
            // The command that takes a reproduction from t_n to t_{n+1} is the tick at the
            // input of t_{n+1} (crate::input's timing): the acceleration of sample n meets
            // those gains. Measured: 2.8-7.2 mm from a lone demo's path, 4.1-10.7 with t_n's.
            let next = &inputs[(n + 1).min(inputs.len() - 1)];
            let c =
                reproducer.tick(next.as_slice(), demo.x[n].as_slice(), demo.dx[n].as_slice())?;
            gains.push(SampleGains {
                kp: c.kp.clone(),
                kv: c.kv.clone(),
            });
        }
        all.push(gains);
    }
    Ok(all)
}

/// The model of a fit, with the metadata reproduction needs.
pub fn trained_model(prepared: &Prepared, fit: EmFit) -> TrainedModel {
    let s = &prepared.settings;
    TrainedModel {
        gmm: fit.gmm,
        info: ModelInfo {
            frame_names: prepared.demos.frame_names.clone(),
            kp: s.kp(),
            kv: s.kv(),
            input: InputSpec {
                kind: s.input(),
                dim: prepared.data.input_dim,
                phase_alpha: s.phase_alpha(),
                phase_tau: prepared.demos.mean_duration(),
                min: (0..prepared.data.input_dim)
                    .map(|k| prepared.data.local[0].row(k).min())
                    .collect(),
                max: (0..prepared.data.input_dim)
                    .map(|k| prepared.data.local[0].row(k).max())
                    .collect(),
            },
            dt: prepared.demos.dt,
            steps: prepared.demos.longest(),
            log_likelihood: fit.log_likelihood,
            iterations: fit.iterations,
            log_likelihood_history: fit.history,
            settings: s.as_settings().clone(),
        },
    }
}

/// Whether the EM that trained `info` converged ([`crate::em::converged`] on its history and
/// settings): `false` when it stopped at `max_iter`.
pub fn converged(info: &ModelInfo) -> bool {
    let s = &info.settings;
    let params = EmParams {
        reg: s.reg,
        tol: s.tol,
        min_iter: s.min_iter,
        max_iter: s.max_iter,
    };
    crate::em::converged(&info.log_likelihood_history, &params)
}

/// What `skill train`, the trainer and Python say when EM stopped at the cap.
pub fn not_converged_warning(info: &ModelInfo) -> String {
    format!(
        "warning: EM did not converge: it stopped at the iteration cap ({} iterations, \
         max_iter = {}) with the mean log-likelihood still gaining more than tol = {} per \
         iteration; the model may be poor: train with a larger --max-iter, or fewer components",
        info.iterations, info.settings.max_iter, info.settings.tol
    )
}

/// Fewer demos per component than this, in a time-driven skill, get
/// [`components_warning`].
pub const MIN_DEMOS_PER_COMPONENT: usize = 2;

/// A warning when K is large for the demos: with fewer than [`MIN_DEMOS_PER_COMPONENT`]
/// demos per component, components fit one demo each (its noise, its pose of the frames), and
/// the model generalises poorly to new situations. Only for time input (time or phase): with
/// task input the components tile the input's range, not the demos.
pub fn components_warning(demos: usize, settings: &TrainingSettings) -> Option<String> {
    let k = settings.components;
    let task = settings.input == skillspring_proto::InputKind::Task;
    (!task && demos < MIN_DEMOS_PER_COMPONENT * k).then(|| {
        format!(
            "warning: {demos} demos for K = {k} components, fewer than {MIN_DEMOS_PER_COMPONENT} \
             per component: components fit single demos and the model generalises poorly; use \
             K <= {} or add demos",
            (demos / MIN_DEMOS_PER_COMPONENT).max(1)
        )
    })
}

/// Trains a model on a demos file; `progress` sees every EM iteration and may cancel.
pub fn train(
    file: &DemosFile,
    settings: &TrainingSettings,
    progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<TrainedModel, TrainError> {
    let prepared = prepare(file, settings)?;
    let fit = fit_prepared(&prepared, progress)?;
    Ok(trained_model(&prepared, fit))
}

/// Smoothing windows (s) tried, shortest first, for the suggestion of a [`NoiseWarning`]: from
/// a few samples at 100 Hz to a good part of a demo of a few seconds.
pub const SUGGESTED_WINDOWS: [f64; 5] = [0.05, 0.1, 0.2, 0.4, 0.8];
/// The ratio a suggested window must bring the measure under.
pub const SUGGESTION_RATIO: f64 = 2.0;

/// Derivative noise dominates the attractor samples of the demos (eq. 1): the model would learn
/// the noise. Its `Display` is the message users see (`skill train`, the trainer's `Done` job).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseWarning {
    /// The measure as trained (with the settings' smoothing, if any).
    pub noise: DerivativeNoise,
    /// The smoothing window the demos were trained with.
    pub smooth: Option<f64>,
    /// The shortest window of [`SUGGESTED_WINDOWS`] (longer than `smooth`) that brings the
    /// ratio under the limit, with the ratio it gives; `None` if none does or nothing is
    /// derived.
    pub suggestion: Option<(f64, f64)>,
}

impl std::fmt::Display for NoiseWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let how = match self.smooth {
            None => "with forward differences (pbdlib's, the default)".to_string(),
            Some(s) => format!("smoothed over {s} s"),
        };
        write!(
            f,
            "warning: derivative noise dominates the attractor samples y = x + dx kv/kp + ddx/kp: \
             {how} they change {:.1} times as much from sample to sample as the positions \
             (above {NOISE_RATIO_LIMIT}), so the model learns noise (flat frame relevance, a path \
             off the demonstrations)",
            self.noise.ratio
        )?;
        match (self.noise.derived, self.suggestion) {
            (false, _) => write!(
                f,
                "; the demos give dx and ddx, which --smooth keeps as given: smooth them, or \
                 drop them and train with --smooth"
            ),
            (true, Some((window, ratio))) => write!(
                f,
                "; train with --smooth {window} (seconds; `smooth={window}` in the Python \
                 client), which brings the ratio to {ratio:.1}"
            ),
            (true, None) => write!(
                f,
                "; even --smooth {} (seconds) leaves it above the limit: check the demos' \
                 positions and time stamps",
                SUGGESTED_WINDOWS[SUGGESTED_WINDOWS.len() - 1]
            ),
        }
    }
}

/// Whether derivative noise dominates the attractor samples of `file` trained with
/// `settings` (`DerivativeNoise::dominates`), and if so the smoothing to try. `Ok(None)`: no
/// warning. Checks demos and settings as [`prepare`] does, so it fails where training fails.
pub fn noise_warning(
    file: &DemosFile,
    settings: &TrainingSettings,
) -> Result<Option<NoiseWarning>, TrainError> {
    let valid = check(settings)?;
    let measure = |smooth: Option<f64>| -> Result<Option<DerivativeNoise>, TrainError> {
        let demos = check_demos_smoothed(file, valid.input(), smooth)?;
        Ok(demos.derivative_noise(valid.kp(), valid.kv()))
    };
    let Some(noise) = measure(valid.smooth())?.filter(DerivativeNoise::dominates) else {
        return Ok(None);
    };
    let mut suggestion = None;
    if noise.derived {
        for window in SUGGESTED_WINDOWS
            .into_iter()
            .filter(|&w| valid.smooth().is_none_or(|s| w > s))
        {
            // A window a demo is too short for is no suggestion.
            if let Ok(Some(tried)) = measure(Some(window)) {
                // Under the limit is not enough: 2 is near a clean demo's 1.0, and 0.1 s (3.5
                // on the 2 mm reach) still leaves paths 14-46 mm off (tests/smoothing.rs).
                if tried.ratio < SUGGESTION_RATIO {
                    suggestion = Some((window, tried.ratio));
                    break;
                }
            }
        }
    }
    Ok(Some(NoiseWarning {
        noise,
        smooth: valid.smooth(),
        suggestion,
    }))
}
