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

/// A time-driven model, 3-D, one frame `frame`, whose attractor jumps from the frame's origin
/// to `(jump, 0, 0)` at t = 0.5 s (`jump` 0: it stays at the origin): two components 0.5 s
/// apart in time with a time spread of 0.05 s (the blend between them takes about 20 ms) and
/// tight spatial covariances; kp 100, one second of motion.
pub fn jump_model(frame: &str, jump: f64) -> ModelFile {
    let (kp, time_var, space_var) = (100.0, 0.05f64.powi(2), 1e-4);
    let component = |t: f64, x: f64| {
        let mu = vec![vec![t, x, 0.0, 0.0]];
        let sigma = vec![(0..4)
            .map(|r| {
                (0..4)
                    .map(|c| match (r, c) {
                        (0, 0) => time_var,
                        (r, c) if r == c => space_var,
                        _ => 0.0,
                    })
                    .collect()
            })
            .collect()];
        (mu, sigma)
    };
    let (mu0, sigma0) = component(0.25, 0.0);
    let (mu1, sigma1) = component(0.75, jump);
    let mut settings = TrainingSettings::with_components(2);
    settings.kp = kp;
    ModelFile {
        priors: vec![0.5, 0.5],
        mu: vec![mu0, mu1],
        sigma: vec![sigma0, sigma1],
        info: ModelInfo {
            frame_names: vec![frame.into()],
            kp,
            kv: (2.0f64 * kp).sqrt(),
            input: InputSpec {
                kind: InputKind::Time,
                dim: 1,
                phase_alpha: 100f64.ln(),
                phase_tau: 1.0,
                min: vec![0.0],
                max: vec![1.0],
            },
            dt: 0.01,
            steps: 100,
            log_likelihood: 0.0,
            iterations: 1,
            log_likelihood_history: vec![0.0],
            settings,
        },
    }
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
