//! The robot side's messages: frame poses, control requests and status replies, telemetry,
//! loop figures.

use serde::{Deserialize, Serialize};

use super::{Message, ReproducerState};

/// A pose of one candidate frame (`<prefix>/frames/<skill>/<frame>`): `world = A local + b`,
/// `a` D*D row-major, `b` D, measured at `captured_ns`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePose {
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    /// When the pose was measured: UNIX time (ns) on the publisher's clock. A reproducer judges
    /// the pose's age on it (a buffered or replayed pose is not fresh), within a tolerance for
    /// the offset between the two hosts' clocks.
    pub captured_ns: u64,
}
impl Message for FramePose {
    const SCHEMA: &'static str = "skillspring/FramePose/2";
}

/// Now as UNIX time in nanoseconds, the clock of `FramePose::captured_ns` (0 if the system
/// clock is before 1970).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlCommand {
    /// Start (or resume) the skill's clock.
    Start,
    /// Pause it (commands keep the attractor where it is).
    Stop,
    /// Back to the start of the skill (t = 0, phase 1), paused.
    Reset,
    /// Time scaling: the skill's clock runs `time_scale` times as fast as the wall clock.
    SetTimeScale,
    /// Follow another skill (its latest model).
    SelectSkill,
    /// Only the status.
    Status,
}

/// A control request to a robot's reproducers (`<prefix>/reproducer/<robot>/control`), sent
/// to every one of them (a robot has one per effector); each one it addresses replies with its
/// `ReproducerStatus`, the others do not reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerControl {
    pub command: ControlCommand,
    /// For `SetTimeScale`.
    pub time_scale: f64,
    /// For `SelectSkill`.
    pub skill: String,
    /// The effector whose reproducer the request is for; `None`: every reproducer of the robot.
    pub effector: Option<u64>,
    /// Who asks, for the reproducer's log: the sender's zenoh session id. Declared by the
    /// sender, so it proves nothing (the router's per-robot rules are the guard).
    pub requester: String,
}
impl Message for ReproducerControl {
    /// Version 2: `effector` and `requester`.
    const SCHEMA: &'static str = "skillspring/ReproducerControl/2";
}

impl ReproducerControl {
    /// `command` to every reproducer of the robot, with no time scale or skill.
    pub fn new(command: ControlCommand) -> Self {
        ReproducerControl {
            command,
            time_scale: 0.0,
            skill: String::new(),
            effector: None,
            requester: String::new(),
        }
    }

    /// Whether the reproducer driving `effector` is addressed.
    pub fn addresses(&self, effector: u64) -> bool {
        self.effector.is_none_or(|e| e == effector)
    }
}

/// A frame of a reproducer's model whose latest pose is older than the configured age.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StaleFrame {
    /// The frame's name in the model.
    pub name: String,
    /// Seconds since its latest good pose arrived; `None` while it has had none.
    pub age_s: Option<f64>,
}

/// Where a reproducer is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerStatus {
    pub robot: String,
    pub skill: String,
    /// The lifecycle state (`lifecycle`): whether the command drives or holds, and why.
    pub state: ReproducerState,
    /// 0 while it has no model.
    pub model_version: u64,
    /// A Start (or autostart) is in force: the skill runs once its frames are fresh.
    pub running: bool,
    /// The skill's clock (s).
    pub t: f64,
    pub time_scale: f64,
    pub ticks: u64,
    /// Bit j set: frame j is older than the configured age.
    pub stale_frames: u64,
    /// The stale frames by name, with their ages (the bits of `stale_frames`).
    pub stale: Vec<StaleFrame>,
    /// The effector this reproducer drives.
    pub effector: u64,
    /// Models refused since start: they did not match the binding (skill, D, input kind,
    /// frame names) or broke a limit (kp); the running model ran on.
    pub refused_models: u64,
    /// Frame poses refused since start (non-finite, singular A, no or a future capture time,
    /// a non-unit effector orientation); the frame kept its last good pose.
    pub refused_poses: u64,
    /// Ticks that failed and were answered with a hold.
    pub tick_errors: u64,
}
impl Message for ReproducerStatus {
    /// Version 3: `stale` and `effector`.
    const SCHEMA: &'static str = "skillspring/ReproducerStatus/3";
}

impl ReproducerStatus {
    /// The state holds the robot as a Stop asks: `Stopped`, or `Idle` with no model to run.
    pub fn holds_as_stopped(&self) -> bool {
        matches!(self.state, ReproducerState::Stopped | ReproducerState::Idle)
    }
}

/// Downsampled state of the loop (`<prefix>/reproducer/<robot>/telemetry`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerTelemetry {
    pub robot: String,
    /// The skill followed and the effector driven: a robot's arms are reproducers of their
    /// own, publishing on the same key.
    pub skill: String,
    pub effector: u64,
    /// The lifecycle state at this tick; telemetry flows in every state (D = 0 without a
    /// model).
    pub state: ReproducerState,
    pub model_version: u64,
    pub state_seq: u64,
    /// The skill's clock (s).
    pub t: f64,
    /// The driving input u (U).
    pub input: Vec<f64>,
    /// y_hat (D), its covariance (D*D), K^P (D*D), the measured x (D).
    pub attractor: Vec<f64>,
    pub attractor_cov: Vec<f64>,
    pub stiffness: Vec<f64>,
    pub x: Vec<f64>,
    /// r_j (P).
    pub relevance: Vec<f64>,
    /// r_jd (P*D, `[j][d]` at `j*D + d`): frame j's relevance along world axis d; each axis
    /// sums to 1 over the frames (docs/method.md, item 8b).
    pub relevance_axes: Vec<f64>,
    pub stale_frames: u64,
    /// With orientation, the effector's measured orientation q and the orientation attractor
    /// q̂ (4 each, `x, y, z, w`); empty without.
    pub q: Vec<f64>,
    pub q_attractor: Vec<f64>,
    /// With orientation, the last Gauss–Newton step of the tick's product and of its GMR
    /// (2, rad: the convergence residuals, docs/method.md item 12); empty without.
    pub orientation_residual: Vec<f64>,
}
impl Message for ReproducerTelemetry {
    /// Version 3: `relevance_axes`; 4: `skill` and `effector`; 5: `q`, `q_attractor` and
    /// `orientation_residual`.
    const SCHEMA: &'static str = "skillspring/ReproducerTelemetry/5";
}

/// Loop statistics (published every second on the telemetry key's `/stats` sibling, and
/// printed at exit): state-to-command latency and tick compute time percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopStats {
    pub ticks: u64,
    /// Ticks whose command left more than one period after the state's timestamp.
    pub late_ticks: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_p999_us: f64,
    pub latency_max_us: f64,
    pub tick_p50_us: f64,
    pub tick_p99_us: f64,
    pub tick_max_us: f64,
    /// The effector this loop drives: a two-armed robot's reproducers publish on one key.
    pub effector: u64,
}
impl Message for LoopStats {
    /// Version 2: `effector`.
    const SCHEMA: &'static str = "skillspring/LoopStats/2";
}
