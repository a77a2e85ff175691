//! Off the loop: a model message becomes a `Prepared` (validated, precomputed Reproducer, frame
//! sources resolved); frame pose messages become pose-slot contents.

use std::collections::HashMap;

use skillspring_ingest::sources::PoseSource;
use skillspring_model::frame::Frame;
use skillspring_model::input::motion_end;
use skillspring_model::realtime::{ReproducerOptions, GMR_REG};
use skillspring_model::stiffness::Stiffness;
use skillspring_model::{Reproducer, TrainedModel};
use skillspring_proto::wire::{FramePose, ModelMessage};
use skillspring_proto::InputKind;

use crate::accept::{ModelShape, Refusal};
use crate::core::{FrameSource, Prepared, MAX_FRAMES};
use crate::handover::POSE_WORDS;

/// How a frame name is bound (from the configuration).
#[derive(Debug, Clone, PartialEq)]
pub enum Binding {
    /// Poses on the skill's own frame key, `<prefix>/frames/<skill>/<NAME>`.
    Stream,
    /// Poses from a named source (`stream:NAME`, `ros2:/TOPIC`, `robot:ROBOT/N`); the skill's
    /// frame key is not read for this frame.
    Source(PoseSource),
    Effector(usize),
    Fixed {
        a: [f64; 9],
        b: [f64; 3],
    },
}

impl Binding {
    /// Whether its poses arrive over zenoh (and so take a pose slot and can go stale).
    pub fn is_streamed(&self) -> bool {
        matches!(self, Binding::Stream | Binding::Source(_))
    }
}

/// The pose slots of streamed frames, and the names whose poses are taken. A name gets a slot
/// only when the reproducer can use its poses: it is bound `NAME=stream` (reserved at start,
/// [`Slots::for_bindings`]) or it is a streamed frame of a model that was prepared. Poses are
/// taken for the bound names and the current model's streamed frames ([`Slots::accept`]);
/// any other name is refused and takes nothing, so publishing on made-up frame names cannot
/// use up the [`MAX_FRAMES`] slots.
///
/// A slot keeps its name for the life of the process: the loop may still be running the
/// previous model, reading its slots, and a pose left in a reused slot would pass for the new
/// frame's until that frame's first pose.
#[derive(Debug, Clone, Default)]
pub struct Slots {
    by_name: HashMap<String, usize>,
    /// Bound to a stream or a source: always taken.
    bound: Vec<String>,
    /// The streamed frames of the current model.
    current: Vec<String>,
}

/// More streamed frames than the loop has pose slots.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("more than {MAX_FRAMES} streamed frames (the loop has {MAX_FRAMES} pose slots)")]
pub struct TooManyFrames;

impl Slots {
    /// Reserves a slot for every frame bound to a stream or a source, in name order.
    pub fn for_bindings(bindings: &HashMap<String, Binding>) -> Result<Slots, TooManyFrames> {
        let mut bound: Vec<String> = bindings
            .iter()
            .filter(|(_, b)| b.is_streamed())
            .map(|(name, _)| name.clone())
            .collect();
        bound.sort();
        let mut slots = Slots::default();
        for name in &bound {
            slots.assign(name)?;
        }
        slots.bound = bound;
        Ok(slots)
    }

    /// The slot a pose for frame `name` goes to, if the reproducer follows that frame now.
    pub fn accept(&self, name: &str) -> Option<usize> {
        let followed = self.bound.iter().chain(&self.current).any(|n| n == name);
        followed.then(|| self.by_name.get(name).copied()).flatten()
    }

    /// Names holding a slot.
    pub fn taken(&self) -> usize {
        self.by_name.len()
    }

    /// What the slots become for a model whose streamed frames are `names` (in order), with
    /// each one's slot; `self` is left as it is until the model is accepted.
    fn with_model(&self, names: &[&str]) -> Result<(Slots, Vec<usize>), TooManyFrames> {
        let mut next = self.clone();
        let slots = names
            .iter()
            .map(|name| next.assign(name))
            .collect::<Result<_, _>>()?;
        next.current = names.iter().map(|n| n.to_string()).collect();
        Ok((next, slots))
    }

    fn assign(&mut self, name: &str) -> Result<usize, TooManyFrames> {
        if let Some(&s) = self.by_name.get(name) {
            return Ok(s);
        }
        let next = self.by_name.len();
        if next >= MAX_FRAMES {
            return Err(TooManyFrames);
        }
        self.by_name.insert(name.to_string(), next);
        Ok(next)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("model {version}: {message}")]
    Invalid { version: u64, message: String },
    /// It does not match the reproducer's binding (`accept`).
    #[error("model {version} refused: {refusal}")]
    Refused { version: u64, refusal: Refusal },
}

/// What a model is prepared against: the followed skill's frame bindings and pose slots, the
/// gains of `--variable-stiffness` (if given) and, for task variables, the input frame.
pub struct Target<'a> {
    pub bindings: &'a HashMap<String, Binding>,
    pub slots: &'a mut Slots,
    pub stiffness: Option<(f64, f64)>,
    pub input_frame: Option<&'a str>,
}

/// Validates a model and prepares it for the loop.
pub fn prepare(
    msg: &ModelMessage,
    bindings: &HashMap<String, Binding>,
    slots: &mut Slots,
    stiffness: Option<(f64, f64)>,
    input_frame: Option<&str>,
) -> Result<Prepared, PrepareError> {
    let target = Target {
        bindings,
        slots,
        stiffness,
        input_frame,
    };
    prepare_checked(msg, target, |_| Ok(())).map(|(p, _)| p)
}

/// The gains the loop drives a model with: `--variable-stiffness KP_MIN KP_MAX`, else the
/// model's constant kp, kv.
pub fn loop_stiffness(variable: Option<(f64, f64)>, kp: f64, kv: f64) -> Stiffness {
    match variable {
        Some((kp_min, kp_max)) => Stiffness::Variable { kp_min, kp_max },
        None => Stiffness::Constant { kp, kv },
    }
}

/// [`prepare`], with the model's shape passed through `check` (the binding) first; the shape
/// comes back with the prepared model, for the binding to record.
pub fn prepare_checked(
    msg: &ModelMessage,
    target: Target<'_>,
    check: impl FnOnce(&ModelShape) -> Result<(), Refusal>,
) -> Result<(Prepared, ModelShape), PrepareError> {
    let Target {
        bindings,
        slots,
        stiffness,
        input_frame,
    } = target;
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
    let shape = ModelShape {
        dim: d,
        input: model.info.input.kind,
        frame_names: model.info.frame_names.clone(),
        kp: model.info.kp,
    };
    check(&shape).map_err(|refusal| PrepareError::Refused {
        version: msg.version,
        refusal,
    })?;
    if d > 3 || u > 3 || p > MAX_FRAMES {
        return Err(invalid(format!("the loop takes D <= 3, U <= 3 and at most {MAX_FRAMES} frames; this model has D = {d}, U = {u}, P = {p}")));
    }
    let options = ReproducerOptions {
        stiffness: loop_stiffness(stiffness, model.info.kp, model.info.kv),
        covariance: Default::default(),
        gmr_reg: GMR_REG,
        relevance: true,
    };
    let reproducer = Reproducer::new(&model.gmm, options).map_err(|e| invalid(e.to_string()))?;
    let (sources, next_slots) = frame_sources(&model.info.frame_names, bindings, slots)
        .map_err(|e| invalid(e.to_string()))?;
    let input_frame = match (model.info.input.kind, input_frame) {
        (InputKind::Task, Some(name)) => Some(
            model
                .info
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
    *slots = next_slots;
    let prepared = Prepared {
        reproducer,
        version: msg.version,
        out_dim: d,
        input_dim: u,
        sources,
        frames: p,
        input_frame,
        generation: 0,
        end_t: motion_end(&model.info.input),
        input: model.info.input,
    };
    Ok((prepared, shape))
}

/// The pose source of each of the model's frames (`bindings`, streamed where none is given),
/// and what `slots` become with its streamed frames; `slots` itself is left as it is until the
/// whole model is accepted.
fn frame_sources(
    names: &[String],
    bindings: &HashMap<String, Binding>,
    slots: &Slots,
) -> Result<([FrameSource; MAX_FRAMES], Slots), TooManyFrames> {
    let binding = |name: &str| bindings.get(name).unwrap_or(&Binding::Stream);
    let streamed: Vec<&str> = names
        .iter()
        .map(String::as_str)
        .filter(|name| binding(name).is_streamed())
        .collect();
    let (next_slots, stream_slots) = slots.with_model(&streamed)?;
    let mut stream_slots = stream_slots.into_iter();
    let mut sources = [FrameSource::Fixed {
        a: identity(),
        b: [0.0; 3],
    }; MAX_FRAMES];
    for (j, name) in names.iter().enumerate() {
        sources[j] = match binding(name) {
            Binding::Stream | Binding::Source(_) => FrameSource::Stream {
                // `streamed` holds exactly these names, in this order.
                slot: stream_slots.next().expect("one slot per streamed frame"),
            },
            Binding::Effector(e) => FrameSource::Effector { effector: *e },
            Binding::Fixed { a, b } => FrameSource::Fixed { a: *a, b: *b },
        };
    }
    Ok((sources, next_slots))
}

pub fn identity() -> [f64; 9] {
    [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
}

/// How a pose arrived: this host's clocks at arrival, the tolerated offset between the
/// publisher's clock and this one, and the skill selection it was taken for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// CLOCK_MONOTONIC at arrival (the loop's clock).
    pub monotonic_ns: u64,
    /// UNIX time at arrival (the clock of `FramePose::captured_ns`).
    pub unix_ns: u64,
    /// A capture time up to this far in the future is taken as now (`--clock-tolerance-ms`).
    pub clock_tolerance_ns: u64,
    /// `Inputs::generation` when the pose was taken.
    pub generation: u64,
}

/// A pose message as slot words (A padded to 3 x 3, b to 3, the capture time on this host's
/// monotonic clock, the selection), checked: sizes, finite numbers, an invertible A (the loop's
/// frames are used through A's inverse), and a capture time that is neither missing nor
/// further in the future than the clock tolerance. The age is judged on the capture time, so
/// a pose that was buffered or replayed arrives already old.
pub fn pose_words(pose: &FramePose, at: &Arrival) -> Result<[f64; POSE_WORDS], String> {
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
    let rows: Vec<Vec<f64>> = pose.a.chunks(d).map(<[f64]>::to_vec).collect();
    Frame::from_rows(&rows, &pose.b, d)
        .and_then(|f| f.inverse_a())
        .map_err(|e| e.to_string())?;
    if pose.captured_ns == 0 {
        return Err("a frame pose needs its capture time (captured_ns, UNIX ns)".into());
    }
    let ahead_ns = pose.captured_ns.saturating_sub(at.unix_ns);
    if ahead_ns > at.clock_tolerance_ns {
        return Err(format!(
            "a frame pose captured {:.1} ms in the future of this host's clock: the clocks are \
             further apart than --clock-tolerance-ms ({:.1} ms); synchronise them (NTP/PTP)",
            ahead_ns as f64 / 1e6,
            at.clock_tolerance_ns as f64 / 1e6
        ));
    }
    let age_ns = at.unix_ns.saturating_sub(pose.captured_ns);
    let mut w = [0.0; POSE_WORDS];
    w[..9].copy_from_slice(&identity());
    for r in 0..d {
        for c in 0..d {
            w[r * 3 + c] = pose.a[r * d + c];
        }
        w[9 + r] = pose.b[r];
    }
    w[12] = at.monotonic_ns.saturating_sub(age_ns) as f64;
    w[13] = at.generation as f64;
    Ok(w)
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use skillspring_model::synthetic::{reach_demos, ReachTask};
    use skillspring_proto::wire::WireModel;

    use super::*;

    fn bindings(pairs: &[(&str, Binding)]) -> HashMap<String, Binding> {
        pairs
            .iter()
            .map(|(n, b)| (n.to_string(), b.clone()))
            .collect()
    }

    #[test]
    fn streamed_bindings_are_reserved_at_start_in_name_order() {
        let slots = Slots::for_bindings(&bindings(&[
            ("goal", Binding::Stream),
            ("other", Binding::Effector(1)),
            ("box", Binding::Stream),
        ]))
        .unwrap();
        assert_eq!(
            (slots.accept("box"), slots.accept("goal")),
            (Some(0), Some(1))
        );
        // An effector-bound frame is not streamed: its poses are not taken.
        assert_eq!(slots.accept("other"), None);
        assert_eq!(slots.taken(), 2);
        let nine: Vec<(String, Binding)> = (0..=MAX_FRAMES)
            .map(|k| (format!("f{k}"), Binding::Stream))
            .collect();
        assert_eq!(
            Slots::for_bindings(&nine.into_iter().collect()).unwrap_err(),
            TooManyFrames
        );
    }

    #[test]
    fn a_flood_of_unknown_frame_names_takes_no_slot() {
        let slots = Slots::for_bindings(&bindings(&[("goal", Binding::Stream)])).unwrap();
        let (slots, model_slots) = slots.with_model(&["start", "goal"]).unwrap();
        assert_eq!(model_slots, [1, 0]);
        for k in 0..1000 {
            assert_eq!(slots.accept(&format!("random-{k}")), None);
        }
        assert_eq!(slots.taken(), 2);
        assert_eq!(
            (slots.accept("goal"), slots.accept("start")),
            (Some(0), Some(1))
        );
        // Six slots are still free for the next model's frames.
        let names: Vec<String> = (0..MAX_FRAMES - 2).map(|k| format!("new{k}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let (slots, model_slots) = slots.with_model(&names).unwrap();
        assert_eq!(model_slots, [2, 3, 4, 5, 6, 7]);
        assert_eq!(slots.accept("new5"), Some(7));
    }

    #[test]
    fn a_new_model_moves_the_accepted_names_but_no_slot_changes_hands() {
        let (slots, _) = Slots::default().with_model(&["start", "goal"]).unwrap();
        let (slots, model_slots) = slots.with_model(&["goal", "box"]).unwrap();
        assert_eq!(model_slots, [1, 2]);
        // The previous model's `start` keeps its slot but its poses are no longer taken.
        assert_eq!(slots.accept("start"), None);
        assert_eq!(
            (slots.accept("goal"), slots.accept("box")),
            (Some(1), Some(2))
        );
        assert_eq!(slots.taken(), 3);
        // A model that needs more slots than are left is refused, and changes nothing.
        let names: Vec<String> = (0..MAX_FRAMES).map(|k| format!("n{k}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        assert_eq!(slots.with_model(&names).unwrap_err(), TooManyFrames);
        assert_eq!(slots.taken(), 3);
        assert_eq!(slots.accept("goal"), Some(1));
    }

    #[test]
    fn a_prepared_model_opens_its_streamed_frames_and_only_those() {
        let demos = reach_demos(&ReachTask {
            dim: 2,
            demos: 4,
            samples: 100,
            ..ReachTask::default()
        });
        let model = skillspring_model::train::train(
            &demos,
            &skillspring_proto::TrainingSettings::with_components(3),
            |_| ControlFlow::Continue(()),
        )
        .unwrap();
        let msg = ModelMessage {
            skill: "reach".into(),
            version: 1,
            model: WireModel::from_model_file(&model.to_file()).unwrap(),
        };
        let bound = bindings(&[("distractor", Binding::Effector(0))]);
        let mut slots = Slots::for_bindings(&bound).unwrap();
        assert_eq!(slots.accept("goal"), None, "no model yet");
        let prepared = prepare(&msg, &bound, &mut slots, None, None).unwrap();
        assert_eq!(
            prepared.sources[..3],
            [
                FrameSource::Stream { slot: 0 },
                FrameSource::Stream { slot: 1 },
                FrameSource::Effector { effector: 0 },
            ]
        );
        assert_eq!(
            (slots.accept("start"), slots.accept("goal")),
            (Some(0), Some(1))
        );
        assert_eq!(slots.accept("distractor"), None);
        assert_eq!(slots.taken(), 2);
    }
}
