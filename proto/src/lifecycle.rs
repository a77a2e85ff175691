//! The reproducer's lifecycle: its states and the one function that moves between them. The
//! loop evaluates [`next`] once per tick from what it sees ([`Situation`]); the state decides
//! whether the skill's clock advances and whether the command drives the robot or holds it
//! (`COMMAND_HOLD`, which the joint side honours by decelerating to rest). The state travels
//! in `ReproducerStatus` and `ReproducerTelemetry` (WIRE.md), by the names below.
//!
//! ```text
//!            model            Start / --autostart          fresh poses
//!   Idle ----------> Ready ----------------------> WaitingForFrames ----> Running <--> Done
//!    ^  (no model:                                   ^   (no pose yet)      |  ^   (end of
//!    |   any state)          Stop / Reset            |                stale |  | fresh  motion)
//!    +-- SelectSkill    any state --------> Stopped  +-- Reset              v  |
//!                                    (only Start leaves it)               HoldingStale
//! ```
//!
//! A Start is refused in `Idle` ("no model yet"): it is not latched, so a model that arrives
//! later does not move the robot without a new Start. A Start in `Done` replays the motion
//! from its beginning (a Reset, then the Start). [`on_start`] is that rule.

use serde::{Deserialize, Serialize};

/// Where a reproducer is. Every state but `Running` and `Done` holds the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum ReproducerState {
    /// No model (none yet, or a SelectSkill dropped the old skill's): hold.
    Idle = 0,
    /// A model, not started (no Start yet, no `--autostart`): hold.
    Ready = 1,
    /// Started, but a streamed frame has had no fresh pose since the motion's start: the clock
    /// does not advance, hold.
    WaitingForFrames = 2,
    /// The skill's clock advances and the command drives the robot (eq. 1).
    Running = 3,
    /// A streamed frame went stale while running (`--on-stale hold`): the clock stops, hold;
    /// back to `Running` from the same skill time when fresh poses return.
    HoldingStale = 4,
    /// An operator's Stop or Reset: hold; only a Start leaves it (a new model, autostart or a
    /// SelectSkill do not).
    Stopped = 5,
    /// The motion's end reached (the input at the end of its training range): the clock stops
    /// and the command keeps the final attractor, driving the robot.
    Done = 6,
}

impl ReproducerState {
    pub const ALL: [ReproducerState; 7] = [
        ReproducerState::Idle,
        ReproducerState::Ready,
        ReproducerState::WaitingForFrames,
        ReproducerState::Running,
        ReproducerState::HoldingStale,
        ReproducerState::Stopped,
        ReproducerState::Done,
    ];

    /// The command drives the robot (`COMMAND_ACTIVE`); otherwise it holds (`COMMAND_HOLD`).
    pub fn drives(self) -> bool {
        matches!(self, ReproducerState::Running | ReproducerState::Done)
    }

    /// The skill's clock advances in this state (only while running).
    pub fn advances_clock(self) -> bool {
        self == ReproducerState::Running
    }

    /// The name WIRE.md, the Python client and the logs use.
    pub fn name(self) -> &'static str {
        match self {
            ReproducerState::Idle => "Idle",
            ReproducerState::Ready => "Ready",
            ReproducerState::WaitingForFrames => "WaitingForFrames",
            ReproducerState::Running => "Running",
            ReproducerState::HoldingStale => "HoldingStale",
            ReproducerState::Stopped => "Stopped",
            ReproducerState::Done => "Done",
        }
    }

    /// The state of `u8` form `v` (as the loop stores it in an atomic); `Idle` for a value no
    /// state has.
    pub fn from_u8(v: u8) -> ReproducerState {
        ReproducerState::ALL
            .get(usize::from(v))
            .copied()
            .unwrap_or(ReproducerState::Idle)
    }
}

impl std::fmt::Display for ReproducerState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What an operator's Start does, from the state the reproducer is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartAction {
    /// Start, or resume from the same skill time (a Stop paused it there).
    Resume,
    /// Back to the motion's start first (a Reset), then start: the motion had ended (`Done`).
    Replay,
}

/// Why a Start is refused in `Idle`.
pub const START_WITHOUT_MODEL: &str =
    "no model yet: Start is refused until a model of the skill is loaded (it is not kept for later)";

/// The rule for a Start in `state`: refused without a model, a replay after the end.
pub fn on_start(state: ReproducerState) -> Result<StartAction, &'static str> {
    match state {
        ReproducerState::Idle => Err(START_WITHOUT_MODEL),
        ReproducerState::Done => Ok(StartAction::Replay),
        _ => Ok(StartAction::Resume),
    }
}

/// What a reproducer does when a streamed frame goes stale while running (`--on-stale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnStale {
    /// Hold (`HoldingStale`) until fresh poses return.
    #[default]
    Hold,
    /// Run on with the frame's last pose (flagged `COMMAND_STALE_FRAME`). A frame that never
    /// had a pose still waits: its pose would be a guess.
    Continue,
}

impl std::str::FromStr for OnStale {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "hold" => Ok(OnStale::Hold),
            "continue" => Ok(OnStale::Continue),
            _ => Err(format!("--on-stale must be hold or continue, got `{s}`")),
        }
    }
}

/// What the loop sees at a tick, all it takes to decide the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Situation {
    /// A model is loaded.
    pub has_model: bool,
    /// A Start (or autostart) is in force.
    pub started: bool,
    /// An operator's Stop or Reset is in force (until a Start).
    pub operator_stopped: bool,
    /// Every streamed frame has had a good pose since the model was loaded.
    pub frames_seen: bool,
    /// Some streamed frame's latest pose is older than the configured age.
    pub frames_stale: bool,
    /// The skill's clock has advanced since the motion's start (a reset).
    pub motion_begun: bool,
    /// The skill's clock has reached the motion's end.
    pub at_end: bool,
}

/// The state for situation `s` with stale frames handled by `on_stale`. A function of the
/// situation alone: the situation carries the history that matters (the operator's Stop, the
/// clock), so a restarted loop, a new model or a reset land in the same state as a fresh start.
pub fn next(s: &Situation, on_stale: OnStale) -> ReproducerState {
    use ReproducerState::*;
    if !s.has_model {
        return Idle;
    }
    if s.operator_stopped {
        return Stopped;
    }
    if !s.started {
        return Ready;
    }
    if !s.frames_seen {
        return WaitingForFrames;
    }
    if s.frames_stale && on_stale == OnStale::Hold {
        return if s.motion_begun {
            HoldingStale
        } else {
            WaitingForFrames
        };
    }
    if s.at_end {
        Done
    } else {
        Running
    }
}

#[cfg(test)]
mod tests {
    use super::ReproducerState::*;
    use super::*;

    /// Running with fresh frames, mid-motion.
    fn running() -> Situation {
        Situation {
            has_model: true,
            started: true,
            operator_stopped: false,
            frames_seen: true,
            frames_stale: false,
            motion_begun: true,
            at_end: false,
        }
    }

    #[test]
    fn without_a_model_it_is_idle_whatever_else_holds() {
        for stopped in [false, true] {
            let s = Situation {
                has_model: false,
                operator_stopped: stopped,
                ..running()
            };
            assert_eq!(next(&s, OnStale::Hold), Idle);
        }
    }

    #[test]
    fn a_model_without_start_is_ready_and_start_waits_for_frames() {
        let ready = Situation {
            started: false,
            motion_begun: false,
            frames_seen: false,
            ..running()
        };
        assert_eq!(next(&ready, OnStale::Hold), Ready);
        let started = Situation {
            started: true,
            ..ready
        };
        assert_eq!(next(&started, OnStale::Hold), WaitingForFrames);
        // `continue` does not run on a frame that never had a pose.
        assert_eq!(next(&started, OnStale::Continue), WaitingForFrames);
        let posed = Situation {
            frames_seen: true,
            ..started
        };
        assert_eq!(next(&posed, OnStale::Hold), Running);
    }

    #[test]
    fn a_stale_frame_holds_mid_motion_and_resumes_when_fresh() {
        let stale = Situation {
            frames_stale: true,
            ..running()
        };
        assert_eq!(next(&stale, OnStale::Hold), HoldingStale);
        assert_eq!(next(&stale, OnStale::Continue), Running);
        assert_eq!(next(&running(), OnStale::Hold), Running);
        // Stale before the motion began (after a reset): waiting, not holding a motion.
        let at_start = Situation {
            motion_begun: false,
            ..stale
        };
        assert_eq!(next(&at_start, OnStale::Hold), WaitingForFrames);
    }

    #[test]
    fn an_operators_stop_sticks_until_start() {
        let stopped = Situation {
            operator_stopped: true,
            ..running()
        };
        assert_eq!(next(&stopped, OnStale::Hold), Stopped);
        // A new model (autostart sets `started`), fresh frames, the end: still stopped.
        for s in [
            Situation {
                at_end: true,
                ..stopped
            },
            Situation {
                frames_stale: true,
                ..stopped
            },
            Situation {
                motion_begun: false,
                ..stopped
            },
        ] {
            assert_eq!(next(&s, OnStale::Continue), Stopped);
        }
        // Start clears the operator's stop.
        let started = Situation {
            operator_stopped: false,
            ..stopped
        };
        assert_eq!(next(&started, OnStale::Hold), Running);
    }

    #[test]
    fn the_end_of_the_motion_is_done_and_done_still_holds_on_stale_frames() {
        let end = Situation {
            at_end: true,
            ..running()
        };
        assert_eq!(next(&end, OnStale::Hold), Done);
        let stale = Situation {
            frames_stale: true,
            ..end
        };
        assert_eq!(next(&stale, OnStale::Hold), HoldingStale);
        assert_eq!(next(&stale, OnStale::Continue), Done);
    }

    #[test]
    fn start_is_refused_without_a_model_and_replays_after_the_end() {
        assert_eq!(on_start(Idle), Err(START_WITHOUT_MODEL));
        assert_eq!(on_start(Done), Ok(StartAction::Replay));
        for s in [Ready, WaitingForFrames, Running, HoldingStale, Stopped] {
            assert_eq!(on_start(s), Ok(StartAction::Resume), "{s}");
        }
    }

    #[test]
    fn only_running_and_done_drive_and_only_running_advances_the_clock() {
        for s in ReproducerState::ALL {
            assert_eq!(s.drives(), matches!(s, Running | Done), "{s}");
            assert_eq!(s.advances_clock(), s == Running, "{s}");
            assert_eq!(ReproducerState::from_u8(s as u8), s);
        }
        assert_eq!(ReproducerState::from_u8(200), Idle);
        assert_eq!("hold".parse(), Ok(OnStale::Hold));
        assert!("pause".parse::<OnStale>().is_err());
    }
}
