//! Model selection by BIC (docs/method.md, item 11): the parameter count against a hand count, and
//! the criterion against its formula on a real fit. That `skill select` picks the K the data
//! was drawn from is checked end to end in `clients/cli/tests/cli.rs`.

use std::ops::ControlFlow;

use skillspring_model::select::{bic, parameter_count, select};
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_model::train::{fit_prepared, prepare};
use skillspring_proto::TrainingSettings;

#[test]
fn parameter_count_is_the_hand_count() {
    // K = 3 components, P = 2 frames, V = 3 (t and a 2-D attractor): per component and frame a
    // mean (3) and a symmetric covariance (3 variances + 3 covariances); the priors have K - 1
    // free values since they sum to 1.
    assert_eq!(parameter_count(3, 2, 3), 2 + 3 * 2 * (3 + 6));
    assert_eq!(parameter_count(3, 2, 3), 56);
    // One component in one frame over [t; y] in 3-D: 4 + 10, no free prior.
    assert_eq!(parameter_count(1, 1, 4), 14);
    // K = 5, P = 3, V = 4: 4 + 15 * (4 + 10).
    assert_eq!(parameter_count(5, 3, 4), 214);
}

#[test]
fn bic_is_minus_twice_the_log_likelihood_plus_the_penalty() {
    assert_eq!(
        bic(-1.5, 400, 3, 2, 3),
        2.0 * 400.0 * 1.5 + 56.0 * 400f64.ln()
    );
    let task = ReachTask {
        samples: 100,
        ..ReachTask::two_frames(2, 4)
    };
    let demos = reach_demos(&task);
    let base = TrainingSettings::with_components(2);
    let rows = select(&demos, &base, 2..=4);
    assert_eq!(rows.len(), 3);
    for row in rows {
        let k = row.components;
        let scored = row.result.unwrap();
        let settings = TrainingSettings {
            components: k,
            ..base.clone()
        };
        let fit = fit_prepared(&prepare(&demos, &settings).unwrap(), |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        // 400 samples, 2 frames, V = 3.
        assert_eq!(scored.parameters, parameter_count(k, 2, 3));
        assert_eq!(scored.log_likelihood, fit.log_likelihood);
        let expected = -2.0 * 400.0 * fit.log_likelihood + scored.parameters as f64 * 400f64.ln();
        assert!(
            (scored.bic - expected).abs() < 1e-9 * expected.abs(),
            "K = {k}: BIC {} vs {expected}",
            scored.bic
        );
    }
}
