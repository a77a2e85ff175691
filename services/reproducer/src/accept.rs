//! Which models a reproducer accepts, and when an accepted model starts the robot. A model must
//! match the reproducer's binding: the followed skill (in the key and in the message), the
//! dimension D and the input kind of the first accepted model, and frame names that are all
//! bound (a `--frame NAME=...` flag, or a frame of the first accepted model, whose unbound
//! frames were taken as streamed), and a constant stiffness kp no larger than the
//! reproducer's bound. A refused model changes nothing: the running one runs on.

use skillspring_proto::InputKind;

/// What the binding check looks at in a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelShape {
    pub dim: usize,
    pub input: InputKind,
    pub frame_names: Vec<String>,
    /// The model's constant stiffness.
    pub kp: f64,
}

/// Why a model was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("it came on the key of skill `{key}`; this reproducer follows `{followed}`")]
    KeySkill { key: String, followed: String },
    #[error("its message names skill `{message}`; this reproducer follows `{followed}`")]
    MessageSkill { message: String, followed: String },
    #[error("it has D = {got}; the running binding has D = {expected}")]
    Dimension { expected: usize, got: usize },
    #[error("its frame `{0}` is not bound (give --frame {0}=SOURCE)")]
    UnboundFrame(String),
    #[error("its input is {got:?}; the running binding's is {expected:?}")]
    InputKind { expected: InputKind, got: InputKind },
    #[error("its stiffness kp = {kp} is above --max-kp {max}")]
    Stiffness { kp: f64, max: f64 },
}

/// The binding a model must match: the bound frame names from the start, D and the input kind
/// once a model was accepted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelBinding {
    /// Names given with `--frame` (kept across [`ModelBinding::forget_models`]).
    flagged: Vec<String>,
    /// The first accepted model's frame names.
    learned: Vec<String>,
    dim: Option<usize>,
    input: Option<InputKind>,
    /// Largest constant kp run (`None`: the reproducer sets its own gains).
    max_kp: Option<f64>,
}

impl ModelBinding {
    /// The binding before any model: the `--frame` names.
    pub fn new(flagged: impl IntoIterator<Item = String>) -> ModelBinding {
        ModelBinding {
            flagged: flagged.into_iter().collect(),
            ..Default::default()
        }
    }

    /// Refuses models whose constant kp is above `max_kp`.
    pub fn with_max_kp(mut self, max_kp: Option<f64>) -> ModelBinding {
        self.max_kp = max_kp;
        self
    }

    /// Whether a model of `shape`, published on `key_skill`'s key with `message_skill` in its
    /// message, matches this binding of a reproducer following `followed`.
    pub fn check(
        &self,
        followed: &str,
        key_skill: &str,
        message_skill: &str,
        shape: &ModelShape,
    ) -> Result<(), Refusal> {
        if key_skill != followed {
            return Err(Refusal::KeySkill {
                key: key_skill.into(),
                followed: followed.into(),
            });
        }
        if message_skill != followed {
            return Err(Refusal::MessageSkill {
                message: message_skill.into(),
                followed: followed.into(),
            });
        }
        if let Some(expected) = self.dim.filter(|d| *d != shape.dim) {
            return Err(Refusal::Dimension {
                expected,
                got: shape.dim,
            });
        }
        // The first model's frames not named by a flag are taken as streamed (the default
        // source), and bound from then on.
        if self.dim.is_some() {
            let bound = |n: &String| self.flagged.contains(n) || self.learned.contains(n);
            if let Some(name) = shape.frame_names.iter().find(|n| !bound(n)) {
                return Err(Refusal::UnboundFrame(name.clone()));
            }
        }
        // False for a NaN kp (or max), which is refused.
        let within_max = |max: &f64| shape.kp <= *max;
        if let Some(max) = self.max_kp.filter(|max| !within_max(max)) {
            return Err(Refusal::Stiffness { kp: shape.kp, max });
        }
        match self.input {
            Some(expected) if expected != shape.input => Err(Refusal::InputKind {
                expected,
                got: shape.input,
            }),
            _ => Ok(()),
        }
    }

    /// Records an accepted model: the first one fixes D, the input kind and the frame names.
    pub fn accept(&mut self, shape: &ModelShape) {
        if self.dim.is_none() {
            self.dim = Some(shape.dim);
            self.input = Some(shape.input);
            self.learned = shape.frame_names.clone();
        }
    }

    /// After a skill switch: the new skill's first model fixes D, input kind and frames anew.
    pub fn forget_models(&mut self) {
        let max_kp = self.max_kp;
        *self = ModelBinding::new(std::mem::take(&mut self.flagged)).with_max_kp(max_kp);
    }
}

/// Whether accepting a model starts the robot: with `--autostart`, only the first accepted
/// model does, and never once an operator has stopped the robot (only a Start leaves Stop).
pub fn autostart_starts(autostart: bool, first_accepted: bool, operator_stopped: bool) -> bool {
    autostart && first_accepted && !operator_stopped
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(dim: usize, input: InputKind, frames: &[&str]) -> ModelShape {
        ModelShape {
            dim,
            input,
            frame_names: frames.iter().map(|s| s.to_string()).collect(),
            kp: 100.0,
        }
    }

    #[test]
    fn a_model_stiffer_than_the_bound_is_refused() {
        let b = ModelBinding::new([]).with_max_kp(Some(1000.0));
        let stiff = ModelShape {
            kp: 1500.0,
            ..shape(3, InputKind::Time, &["goal"])
        };
        assert_eq!(
            b.check("reach", "reach", "reach", &stiff),
            Err(Refusal::Stiffness {
                kp: 1500.0,
                max: 1000.0
            })
        );
        let nan = ModelShape {
            kp: f64::NAN,
            ..stiff.clone()
        };
        assert!(b.check("reach", "reach", "reach", &nan).is_err());
        assert_eq!(
            b.clone()
                .with_max_kp(None)
                .check("reach", "reach", "reach", &stiff),
            Ok(())
        );
        let mut switched = b.clone();
        switched.forget_models();
        assert!(switched.check("reach", "reach", "reach", &stiff).is_err());
    }

    fn bound_after_first() -> ModelBinding {
        let mut b = ModelBinding::new(["goal".to_string()]);
        let first = shape(3, InputKind::Time, &["start", "goal"]);
        assert_eq!(b.check("reach", "reach", "reach", &first), Ok(()));
        b.accept(&first);
        b
    }

    #[test]
    fn a_model_like_the_first_is_accepted() {
        let b = bound_after_first();
        let same = shape(3, InputKind::Time, &["goal", "start"]);
        assert_eq!(b.check("reach", "reach", "reach", &same), Ok(()));
    }

    #[test]
    fn each_mismatch_is_refused_with_its_reason() {
        let b = bound_after_first();
        let good = shape(3, InputKind::Time, &["start", "goal"]);
        assert_eq!(
            b.check("reach", "wave", "reach", &good),
            Err(Refusal::KeySkill {
                key: "wave".into(),
                followed: "reach".into()
            })
        );
        assert_eq!(
            b.check("reach", "reach", "wave", &good),
            Err(Refusal::MessageSkill {
                message: "wave".into(),
                followed: "reach".into()
            })
        );
        assert_eq!(
            b.check(
                "reach",
                "reach",
                "reach",
                &shape(2, InputKind::Time, &["start", "goal"])
            ),
            Err(Refusal::Dimension {
                expected: 3,
                got: 2
            })
        );
        let renamed = shape(3, InputKind::Time, &["start", "elsewhere"]);
        let refused = b.check("reach", "reach", "reach", &renamed).unwrap_err();
        assert_eq!(refused, Refusal::UnboundFrame("elsewhere".into()));
        assert_eq!(
            refused.to_string(),
            "its frame `elsewhere` is not bound (give --frame elsewhere=SOURCE)"
        );
        assert_eq!(
            b.check(
                "reach",
                "reach",
                "reach",
                &shape(3, InputKind::Phase, &["goal"])
            ),
            Err(Refusal::InputKind {
                expected: InputKind::Time,
                got: InputKind::Phase
            })
        );
    }

    #[test]
    fn a_later_model_does_not_move_the_binding_and_a_skill_switch_resets_it() {
        let mut b = bound_after_first();
        b.accept(&shape(3, InputKind::Time, &["goal"]));
        let two_d = shape(2, InputKind::Phase, &["goal", "box"]);
        assert!(b.check("reach", "reach", "reach", &two_d).is_err());
        b.forget_models();
        assert_eq!(b.check("wave", "wave", "wave", &two_d), Ok(()));
        assert_eq!(b, ModelBinding::new(["goal".to_string()]));
    }

    #[test]
    fn autostart_starts_only_the_first_model_and_never_after_a_stop() {
        assert!(autostart_starts(true, true, false));
        // A new model after Stop leaves the robot stopped.
        assert!(!autostart_starts(true, true, true));
        // Only the first accepted model starts it.
        assert!(!autostart_starts(true, false, false));
        assert!(!autostart_starts(false, true, false));
    }
}
