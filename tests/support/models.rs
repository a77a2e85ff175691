//! Models the tests hand to a reproducer: one built by hand whose attractor is known at every
//! time, and (feature `model`) ones trained on synthetic reach demonstrations.

use skillspring_proto::wire::{ModelMessage, WireModel};
use skillspring_proto::{InputKind, InputSpec, ModelFile, ModelInfo, TrainingSettings};

/// The model message of version `version` of `skill`.
pub fn model_message(skill: &str, version: u64, file: &ModelFile) -> ModelMessage {
    ModelMessage {
        skill: skill.into(),
        version,
        model: WireModel::from_model_file(file).expect("a model the wire carries"),
    }
}

/// A time-driven model, 3-D, in one frame `frame`, built by hand: one component per `(t,
/// attractor)` of `centres`, its time variance `time_var` (s^2), its spatial covariance
/// `space_var` on the diagonal, equal priors; kp `kp`, `seconds` of motion.
pub fn time_model(
    frame: &str,
    centres: &[(f64, [f64; 3])],
    time_var: f64,
    space_var: f64,
    kp: f64,
    seconds: f64,
) -> ModelFile {
    let k = centres.len();
    let sigma = || {
        vec![(0..4)
            .map(|r| {
                (0..4)
                    .map(|c| match (r, c) {
                        (0, 0) => time_var,
                        (r, c) if r == c => space_var,
                        _ => 0.0,
                    })
                    .collect()
            })
            .collect()]
    };
    let mut settings = TrainingSettings::with_components(k);
    settings.kp = kp;
    ModelFile {
        mu_q: None,
        priors: vec![1.0 / k as f64; k],
        mu: centres
            .iter()
            .map(|(t, x)| vec![vec![*t, x[0], x[1], x[2]]])
            .collect(),
        sigma: (0..k).map(|_| sigma()).collect(),
        info: ModelInfo {
            frame_names: vec![frame.into()],
            kp,
            kv: (2.0f64 * kp).sqrt(),
            input: InputSpec {
                kind: InputKind::Time,
                dim: 1,
                phase_alpha: 100f64.ln(),
                phase_tau: seconds,
                min: vec![0.0],
                max: vec![seconds],
            },
            dt: 0.01,
            steps: (seconds / 0.01).round() as usize,
            log_likelihood: 0.0,
            iterations: 1,
            log_likelihood_history: vec![0.0],
            settings,
        },
    }
}

/// A time-driven model, 3-D, one frame `frame`, whose attractor jumps from the frame's origin
/// to `(jump, 0, 0)` at t = 0.5 s (`jump` 0: it stays at the origin): two components 0.5 s
/// apart in time with a time spread of 0.05 s (the blend between them takes about 20 ms) and
/// tight spatial covariances; kp 100, one second of motion.
pub fn jump_model(frame: &str, jump: f64) -> ModelFile {
    let centres = [(0.25, [0.0; 3]), (0.75, [jump, 0.0, 0.0])];
    time_model(frame, &centres, 0.05f64.powi(2), 1e-4, 100.0, 1.0)
}

/// A model trained with K = `components` on the reach demonstrations of `task`.
#[cfg(feature = "model")]
pub fn trained_reach(
    task: &skillspring_model::synthetic::ReachTask,
    components: usize,
) -> ModelFile {
    use std::ops::ControlFlow;

    let demos = skillspring_model::synthetic::reach_demos(task);
    skillspring_model::train::train(
        &demos,
        &TrainingSettings::with_components(components),
        |_| ControlFlow::Continue(()),
    )
    .expect("a reach model")
    .to_file()
}
