//! From a demos file and settings to a trained model: check, transform, initialise, EM.

use std::ops::ControlFlow;

use skillspring_proto::{DemosFile, InitKind, InputSpec, ModelInfo, TrainingSettings};

use crate::demos::{check_demos, CheckedDemos, DemosError, Preparation, TrainingData};
use crate::em::{fit, init_kmeans, init_time_based, EmError, EmFit, EmParams, EmProgress};
use crate::model::TrainedModel;
use crate::settings::{check, SettingsError, ValidSettings};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    #[error("settings: {0}")]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Demos(#[from] DemosError),
    #[error("EM: {0}")]
    Em(#[from] EmError),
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
    pub settings: ValidSettings,
}

/// Checks settings and demos, and builds the training data (eq. 1 then eq. 4's projection).
pub fn prepare(file: &DemosFile, settings: &TrainingSettings) -> Result<Prepared, TrainError> {
    let settings = check(settings)?;
    let demos = check_demos(file, settings.input())?;
    let prep = Preparation {
        kp: settings.kp(),
        kv: settings.kv(),
        input: settings.input(),
        phase_alpha: settings.phase_alpha(),
    };
    let data = demos.training_data(&prep)?;
    Ok(Prepared {
        demos,
        data,
        settings,
    })
}

/// Initialisation and EM on prepared data (what `skill bench` times).
pub fn fit_prepared(
    prepared: &Prepared,
    progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, EmError> {
    let s = &prepared.settings;
    let init = match s.init() {
        InitKind::Time => init_time_based(&prepared.data, s.components(), s.init_reg())?,
        InitKind::Kmeans => init_kmeans(&prepared.data, s.components(), s.init_reg(), s.seed())?,
    };
    let params = EmParams {
        reg: s.reg(),
        tol: s.tol(),
        min_iter: s.min_iter(),
        max_iter: s.max_iter(),
    };
    fit(&prepared.data, init, &params, progress)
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
