//! Model selection by the Bayesian information criterion (docs/method.md, item 11).

use std::ops::ControlFlow;

use skillspring_proto::{DemosFile, TrainingSettings};

use crate::train::{fit_prepared, prepare, TrainError};

/// Free parameters of a TP-GMM: `(K - 1) + K P (V + V (V + 1) / 2)`.
pub fn parameter_count(k: usize, p: usize, v: usize) -> usize {
    (k - 1) + k * p * (v + v * (v + 1) / 2)
}

/// `BIC = -2 N LL_mean + n_params log N`; lower is better.
pub fn bic(mean_log_likelihood: f64, samples: usize, k: usize, p: usize, v: usize) -> f64 {
    -2.0 * samples as f64 * mean_log_likelihood
        + parameter_count(k, p, v) as f64 * (samples as f64).ln()
}

/// One row of a BIC table.
#[derive(Debug, Clone, PartialEq)]
pub struct BicRow {
    pub components: usize,
    /// The fit's outcome: `(mean log-likelihood, iterations, parameters, BIC)` or why it failed.
    pub result: Result<BicFit, TrainError>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BicFit {
    pub log_likelihood: f64,
    pub iterations: usize,
    pub parameters: usize,
    pub bic: f64,
}

/// Trains with every K in `components` (other settings from `base`) and scores each by BIC.
pub fn select(
    file: &DemosFile,
    base: &TrainingSettings,
    components: impl IntoIterator<Item = usize>,
) -> Vec<BicRow> {
    components
        .into_iter()
        .map(|k| {
            let settings = TrainingSettings {
                components: k,
                ..base.clone()
            };
            let result = prepare(file, &settings).and_then(|prepared| {
                let fit = fit_prepared(&prepared, |_| ControlFlow::Continue(()))?;
                let (n, p, v) = (
                    prepared.data.samples(),
                    prepared.data.frames(),
                    prepared.data.dim(),
                );
                Ok(BicFit {
                    log_likelihood: fit.log_likelihood,
                    iterations: fit.iterations,
                    parameters: parameter_count(k, p, v),
                    bic: bic(fit.log_likelihood, n, k, p, v),
                })
            });
            BicRow {
                components: k,
                result,
            }
        })
        .collect()
}
