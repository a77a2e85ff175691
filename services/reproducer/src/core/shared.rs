//! What the loop shares with the threads around it, all lock-free, in parts typed by who
//! writes them: the operator's [`Inputs`] (written by the control handler and the model
//! hand-over, read by the loop), the loop's [`Status`] (written only by the loop, this module's
//! parent; read by the handlers and telemetry), and the mailboxes (models in, retired models
//! back, pose slots, telemetry and transitions out). Behind the methods are plain atomics with
//! the orderings the loop needs: nothing allocates, locks or waits.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};

use skillspring_model::orientation::OrientationCommand;
use skillspring_proto::lifecycle::ReproducerState;
use skillspring_proto::quat;

use super::{Prepared, MAX_FRAMES};
use crate::handover::{Mailbox, PoseSlot, Ring};

/// The loop's shared state.
pub struct Shared {
    pub inputs: Inputs,
    pub status: Status,
    /// New models in; replaced ones handed back to be freed off the loop.
    pub models: Mailbox<Prepared>,
    pub retired: Mailbox<Prepared>,
    pub poses: [PoseSlot; MAX_FRAMES],
    pub telemetry: Ring<TelemetryRecord, 256>,
    /// Every change of lifecycle state, for the log (a full ring drops the newest, counted).
    pub transitions: Ring<Transition, 64>,
}

impl Default for Shared {
    fn default() -> Self {
        Shared {
            inputs: Inputs::default(),
            status: Status::default(),
            models: Mailbox::default(),
            retired: Mailbox::default(),
            poses: std::array::from_fn(|_| PoseSlot::default()),
            telemetry: Ring::new(TelemetryRecord::default()),
            transitions: Ring::new(Transition::default()),
        }
    }
}

/// What a request asks of the loop's run flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Run {
    /// An operator's Start: clears a Stop and runs.
    Start,
    /// An operator's Stop (or Reset): holds until a Start, across new models.
    Stop,
    /// Runs without clearing an operator's Stop (an autostart checks it first).
    Autostart,
    /// Holds without an operator's Stop (a SelectSkill: the new skill starts by a Start).
    Hold,
}

/// What operators (and the service) ask of the loop; the loop only reads these.
pub struct Inputs {
    /// A Start (or an autostart) is in force.
    running: AtomicBool,
    /// An operator's Stop or Reset is in force, until a Start (`ReproducerState::Stopped`).
    operator_stopped: AtomicBool,
    /// Bumped by a SelectSkill: the loop drops the model it runs (an earlier selection's) and
    /// goes back to the motion's start; pose slots written for an earlier selection are ignored.
    generation: AtomicU64,
    /// Bumped to ask for a reset: the next state is the motion's start (skill time 0).
    reset: AtomicU64,
    /// f64 bits.
    time_scale: AtomicU64,
    /// The service is shutting down: the loop thread and the model poll end.
    shutdown: AtomicBool,
}

impl Default for Inputs {
    fn default() -> Self {
        Inputs {
            running: AtomicBool::new(false),
            operator_stopped: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            reset: AtomicU64::new(0),
            time_scale: AtomicU64::new(1f64.to_bits()),
            shutdown: AtomicBool::new(false),
        }
    }
}

impl Inputs {
    /// Sets the run flags as `run` asks (the operator's Stop first: the loop never sees a
    /// Start's run with the Stop it clears).
    pub fn set(&self, run: Run) {
        let (running, operator_stopped) = match run {
            Run::Start => (true, Some(false)),
            Run::Stop => (false, Some(true)),
            Run::Autostart => (true, None),
            Run::Hold => (false, None),
        };
        if let Some(stopped) = operator_stopped {
            self.operator_stopped.store(stopped, Ordering::Relaxed);
        }
        self.running.store(running, Ordering::Relaxed);
    }

    /// Asks for a reset; returns its number (the loop has applied it once
    /// [`Status::reset_applied`] reaches it).
    pub fn request_reset(&self) -> u64 {
        self.reset.fetch_add(1, Ordering::Relaxed) + 1
    }

    pub fn set_time_scale(&self, time_scale: f64) {
        self.time_scale
            .store(time_scale.to_bits(), Ordering::Relaxed);
    }

    /// A new skill selection (SelectSkill); returns the earlier one.
    pub fn select(&self) -> u64 {
        self.generation.fetch_add(1, Ordering::AcqRel)
    }

    /// The service's shutdown: the loop thread and the model poll end.
    pub fn shut_down(&self) {
        self.shutdown.store(true, Ordering::Relaxed);
    }

    pub fn running(&self) -> bool {
        self.running.load(Ordering::Relaxed)
    }

    pub fn operator_stopped(&self) -> bool {
        self.operator_stopped.load(Ordering::Relaxed)
    }

    /// The skill selection in force (acquire: what was written for it before is seen).
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    /// The last reset asked for.
    pub fn reset(&self) -> u64 {
        self.reset.load(Ordering::Relaxed)
    }

    pub fn time_scale(&self) -> f64 {
        f64::from_bits(self.time_scale.load(Ordering::Relaxed))
    }

    pub fn shutting_down(&self) -> bool {
        self.shutdown.load(Ordering::Relaxed)
    }
}

/// What the loop says of itself: written by the loop only (`core`'s methods), read by anyone.
pub struct Status {
    /// `ReproducerState as u8`.
    state: AtomicU8,
    /// The skill's clock (f64 bits).
    t: AtomicU64,
    ticks: AtomicU64,
    /// The model version run (0: none).
    version: AtomicU64,
    /// Bit j: frame j is stale.
    stale: AtomicU64,
    /// When frame j of the model run last had a good pose (this host's monotonic ns; 0: never),
    /// for the status's stale frames and their ages.
    posed_ns: [AtomicU64; MAX_FRAMES],
    /// Frame poses the loop could not apply and skipped, keeping the frame's last good pose: a
    /// non-finite or singular `A` in a pose slot, an effector pose with a non-finite number.
    frames_refused: AtomicU64,
    /// Ticks that failed (`Core::step` returned an error) and were answered with
    /// `COMMAND_HOLD` (`core::answer`).
    tick_errors: AtomicU64,
    /// The last reset the loop has applied (and published the status of).
    reset_applied: AtomicU64,
}

impl Default for Status {
    fn default() -> Self {
        Status {
            state: AtomicU8::new(ReproducerState::Idle as u8),
            t: AtomicU64::new(0),
            ticks: AtomicU64::new(0),
            version: AtomicU64::new(0),
            stale: AtomicU64::new(0),
            posed_ns: std::array::from_fn(|_| AtomicU64::new(0)),
            frames_refused: AtomicU64::new(0),
            tick_errors: AtomicU64::new(0),
            reset_applied: AtomicU64::new(0),
        }
    }
}

/// The loop's writes, visible to `core` only.
impl Status {
    /// The tick's state, clock and stale frames.
    pub(in crate::core) fn publish(&self, state: ReproducerState, t: f64, stale: u64) {
        self.t.store(t.to_bits(), Ordering::Relaxed);
        self.state.store(state as u8, Ordering::Relaxed);
        self.stale.store(stale, Ordering::Relaxed);
    }

    /// Reset `reset` is applied (after [`Status::publish`]: a control reply that sees it
    /// applied also sees its clock).
    pub(in crate::core) fn apply_reset(&self, reset: u64) {
        if reset != self.reset_applied.load(Ordering::Relaxed) {
            self.reset_applied.store(reset, Ordering::Release);
        }
    }

    pub(in crate::core) fn set_ticks(&self, ticks: u64) {
        self.ticks.store(ticks, Ordering::Relaxed);
    }

    pub(in crate::core) fn set_version(&self, version: u64) {
        self.version.store(version, Ordering::Relaxed);
    }

    pub(in crate::core) fn set_posed(&self, frame: usize, ns: u64) {
        self.posed_ns[frame].store(ns, Ordering::Relaxed);
    }

    pub(in crate::core) fn count_refused_frame(&self) {
        self.frames_refused.fetch_add(1, Ordering::Relaxed);
    }

    pub(in crate::core) fn count_tick_error(&self) {
        self.tick_errors.fetch_add(1, Ordering::Relaxed);
    }
}

/// The status as one reading (each part read once, relaxed: the parts may be a tick apart).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusNow {
    pub state: ReproducerState,
    /// The skill time of the state last answered (s).
    pub t: f64,
    pub ticks: u64,
    /// The model version run (0: none).
    pub version: u64,
    /// Bit j: frame j is stale.
    pub stale: u64,
    pub frames_refused: u64,
    pub tick_errors: u64,
}

/// Anyone's reads.
impl Status {
    pub fn read(&self) -> StatusNow {
        let relaxed = |a: &AtomicU64| a.load(Ordering::Relaxed);
        StatusNow {
            state: ReproducerState::from_u8(self.state.load(Ordering::Relaxed)),
            t: f64::from_bits(relaxed(&self.t)),
            ticks: relaxed(&self.ticks),
            version: relaxed(&self.version),
            stale: relaxed(&self.stale),
            frames_refused: relaxed(&self.frames_refused),
            tick_errors: relaxed(&self.tick_errors),
        }
    }

    /// The ticks answered so far (what a control reply waits on).
    pub fn ticks(&self) -> u64 {
        self.ticks.load(Ordering::Relaxed)
    }

    /// When frame j last had a good pose (monotonic ns, 0: never); frames from
    /// [`MAX_FRAMES`] on: 0.
    pub fn posed_ns(&self, frame: usize) -> u64 {
        self.posed_ns
            .get(frame)
            .map_or(0, |p| p.load(Ordering::Relaxed))
    }

    /// The last reset applied (acquire: the status it published is seen).
    pub fn reset_applied(&self) -> u64 {
        self.reset_applied.load(Ordering::Acquire)
    }
}

/// One downsampled snapshot of the loop, for telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryRecord {
    pub state: ReproducerState,
    pub state_seq: u64,
    pub model_version: u64,
    pub t: f64,
    pub d: usize,
    pub u_dim: usize,
    pub p: usize,
    pub input: [f64; 3],
    pub attractor: [f64; 3],
    pub attractor_cov: [f64; 9],
    pub stiffness: [f64; 9],
    pub x: [f64; 3],
    pub relevance: [f64; MAX_FRAMES],
    /// r_jd at `j*d + k`, P x D (D at most 3).
    pub relevance_axes: [f64; MAX_FRAMES * 3],
    pub stale: u64,
    /// With a model that has orientation: the hand's q and the attractor q̂ (`[x, y, z, w]`).
    pub orientation: bool,
    pub q: [f64; 4],
    pub q_attractor: [f64; 4],
    /// The last Gauss–Newton step of the tick's product and of its GMR.
    pub orientation_residual: [f64; 2],
}

impl TelemetryRecord {
    /// The orientation part, for a model with orientation: the hand's `q`, the tick's q̂ and
    /// its convergence residuals.
    pub fn set_orientation(&mut self, q: [f64; 4], command: Option<&OrientationCommand>) {
        self.orientation = command.is_some();
        if let Some(o) = command {
            (self.q, self.q_attractor) = (q, o.attractor);
            self.orientation_residual = [o.product_residual, o.gmr_residual];
        }
    }
}

impl Default for TelemetryRecord {
    fn default() -> Self {
        TelemetryRecord {
            state: ReproducerState::Idle,
            state_seq: 0,
            model_version: 0,
            t: 0.0,
            d: 0,
            u_dim: 0,
            p: 0,
            input: [0.0; 3],
            attractor: [0.0; 3],
            orientation: false,
            q: quat::IDENTITY,
            q_attractor: quat::IDENTITY,
            orientation_residual: [0.0; 2],
            attractor_cov: [0.0; 9],
            stiffness: [0.0; 9],
            x: [0.0; 3],
            relevance: [0.0; MAX_FRAMES],
            relevance_axes: [0.0; MAX_FRAMES * 3],
            stale: 0,
        }
    }
}

/// A change of lifecycle state, as the loop saw it: logged off the loop with its cause.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub from: ReproducerState,
    pub to: ReproducerState,
    /// The skill's clock at the change (s).
    pub t: f64,
    /// The model version run (0: none).
    pub model_version: u64,
    /// Bit j: frame j was stale at the change.
    pub stale: u64,
}

impl Default for Transition {
    fn default() -> Self {
        Transition {
            from: ReproducerState::Idle,
            to: ReproducerState::Idle,
            t: 0.0,
            model_version: 0,
            stale: 0,
        }
    }
}
