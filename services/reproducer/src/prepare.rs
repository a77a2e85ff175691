//! Off the loop: a model message becomes a `Prepared` (validated, precomputed Reproducer, frame
//! sources resolved); frame pose messages become pose-slot contents.

use std::collections::HashMap;

use skillspring_model::reproducer::{ReproducerOptions, GMR_REG};
use skillspring_model::stiffness::Stiffness;
use skillspring_model::{Reproducer, TrainedModel};
use skillspring_proto::wire::{FramePose, ModelMessage};
use skillspring_proto::InputKind;

use crate::core::{FrameSource, Prepared, MAX_FRAMES};
use crate::handover::POSE_WORDS;

/// How a frame name is bound (from the configuration).
#[derive(Debug, Clone, PartialEq)]
pub enum Binding {
    Stream,
    Effector(usize),
    Fixed { a: [f64; 9], b: [f64; 3] },
}

/// Names of streamed frames and their pose slots, assigned on first use.
#[derive(Debug, Default)]
pub struct Slots {
    by_name: HashMap<String, usize>,
}

impl Slots {
    pub fn slot(&mut self, name: &str) -> Option<usize> {
        if let Some(&s) = self.by_name.get(name) {
            return Some(s);
        }
        let next = self.by_name.len();
        (next < MAX_FRAMES).then(|| {
            self.by_name.insert(name.to_string(), next);
            next
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("model {version}: {message}")]
    Invalid { version: u64, message: String },
}

/// Validates a model and prepares it for the loop.
pub fn prepare(
    msg: &ModelMessage,
    bindings: &HashMap<String, Binding>,
    slots: &mut Slots,
    stiffness: Option<(f64, f64)>,
    input_frame: Option<&str>,
) -> Result<Prepared, PrepareError> {
    let invalid = |message: String| PrepareError::Invalid {
        version: msg.version,
        message,
    };
    let file = msg
        .model
        .to_model_file()
        .map_err(|e| invalid(e.to_string()))?;
    let model = TrainedModel::from_file(&file).map_err(|e| invalid(e.to_string()))?;
    let (d, u, p) = (model.gmm.out_dim(), model.gmm.input_dim, model.gmm.frames());
    if d > 3 || u > 3 || p > MAX_FRAMES {
        return Err(invalid(format!("the loop takes D <= 3, U <= 3 and at most {MAX_FRAMES} frames; this model has D = {d}, U = {u}, P = {p}")));
    }
    let stiffness = match stiffness {
        Some((kp_min, kp_max)) => Stiffness::Variable { kp_min, kp_max },
        None => Stiffness::Constant {
            kp: model.kp,
            kv: model.kv,
        },
    };
    let options = ReproducerOptions {
        stiffness,
        covariance: Default::default(),
        gmr_reg: GMR_REG,
        relevance: true,
    };
    let reproducer = Reproducer::new(&model.gmm, options).map_err(|e| invalid(e.to_string()))?;
    let mut sources = [FrameSource::Fixed {
        a: identity(),
        b: [0.0; 3],
    }; MAX_FRAMES];
    for (j, name) in model.frame_names.iter().enumerate() {
        sources[j] = match bindings.get(name).unwrap_or(&Binding::Stream) {
            Binding::Stream => FrameSource::Stream {
                slot: slots
                    .slot(name)
                    .ok_or_else(|| invalid(format!("more than {MAX_FRAMES} streamed frames")))?,
            },
            Binding::Effector(e) => FrameSource::Effector { effector: *e },
            Binding::Fixed { a, b } => FrameSource::Fixed { a: *a, b: *b },
        };
    }
    let input_frame = match (model.input.kind, input_frame) {
        (InputKind::Task, Some(name)) => Some(
            model
                .frame_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| {
                    invalid(format!(
                        "input frame `{name}` is not one of the model's frames"
                    ))
                })?,
        ),
        (InputKind::Task, None) => {
            return Err(invalid(
                "the model is driven by task variables: give --input-frame NAME".into(),
            ))
        }
        _ => None,
    };
    let mut input_min = [f64::NEG_INFINITY; 3];
    let mut input_max = [f64::INFINITY; 3];
    for k in 0..u {
        if let (Some(&lo), Some(&hi)) = (model.input.min.get(k), model.input.max.get(k)) {
            (input_min[k], input_max[k]) = (lo, hi);
        }
    }
    Ok(Prepared {
        reproducer,
        version: msg.version,
        out_dim: d,
        input_dim: u,
        input: model.input.kind,
        phase_alpha: model.input.phase_alpha,
        phase_tau: model.input.phase_tau,
        input_min,
        input_max,
        sources,
        frames: p,
        input_frame,
    })
}

pub fn identity() -> [f64; 9] {
    [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
}

/// A pose message as slot words (A padded to 3 x 3, b to 3, then the receive time), checked.
pub fn pose_words(pose: &FramePose, received_ns: u64) -> Result<[f64; POSE_WORDS], String> {
    let d = pose.b.len();
    if !(1..=3).contains(&d) || pose.a.len() != d * d {
        return Err(format!(
            "a frame pose needs A with D*D numbers and b with D (D <= 3); got {} and {}",
            pose.a.len(),
            d
        ));
    }
    if pose.a.iter().chain(&pose.b).any(|v| !v.is_finite()) {
        return Err("a frame pose holds a non-finite number".into());
    }
    let mut w = [0.0; POSE_WORDS];
    w[..9].copy_from_slice(&identity());
    for r in 0..d {
        for c in 0..d {
            w[r * 3 + c] = pose.a[r * d + c];
        }
        w[9 + r] = pose.b[r];
    }
    w[12] = received_ns as f64;
    Ok(w)
}
