//! One control tick, as a small state machine the real-time thread drives: take a new model
//! if one is waiting, refresh the frames that changed, decide the lifecycle state
//! (`skillspring_proto::lifecycle`), advance the skill's clock if the state runs, run the
//! model's `Reproducer::tick` (GMR, gains, eq. 1) from the measured state, and fill the
//! command: driving in `Running` and `Done`, `COMMAND_HOLD` in every other state. No
//! allocation, no lock, no logging, no await (tests/loop_alloc.rs counts).
//!
//! Input timing is `skill reproduce`'s (`skillspring_model::input`): the state measured at
//! skill time `tau` is answered with the input for `tau + dt`, dt = the joint side's period
//! times the time scale, i.e. the time of the state the command produces (pbdlib's
//! `t_n = n dt` for the step from `x_{n-1}` to `x_n`). Fed the states of an offline
//! reproduction, the loop's commands equal its rows (tests/online_offline.rs).
//!
//! Budget: the tick's own compute is a few microseconds (see `skill bench`); the rest of the
//! 1 ms period is the joint side's.

use skillspring_model::input::input_at;
use skillspring_model::orientation::OrientationCommand;
use skillspring_model::realtime::ReproducerError;
use skillspring_model::Reproducer;
use skillspring_proto::lifecycle::{next, OnStale, ReproducerState, Situation};
use skillspring_proto::quat;
use skillspring_proto::shm::{
    Command, EffectorCommand, RobotState, COMMAND_ACTIVE, COMMAND_HOLD, COMMAND_ORIENTATION,
    COMMAND_STALE_FRAME, MAX_EFFECTORS,
};
use skillspring_proto::InputSpec;

use crate::handover::POSE_WORDS;

pub mod shared;
pub use shared::{Inputs, Run, Shared, Status, StatusNow, TelemetryRecord, Transition};

/// Frames a reproducer follows at most (slots for zenoh-streamed poses).
pub const MAX_FRAMES: usize = 8;

/// Damping (1/s) of the axes of its effector the skill does not drive (beyond a 2-D skill's):
/// `a = -UNDRIVEN_DAMPING v`, so they come to rest in about 0.2 s instead of drifting with the
/// velocity a push gave them. The other effectors are not this command's: each effector has a
/// board of its own (`proto::shm::command_board`), and the joint side holds one nobody drives.
pub const UNDRIVEN_DAMPING: f64 = 20.0;

/// Where a candidate frame's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameSource {
    /// The zenoh stream written into pose slot `slot`.
    Stream { slot: usize },
    /// The measured pose of one of the robot's effectors (the paper's bimanual coupling).
    Effector { effector: usize },
    /// A fixed pose: A (3 x 3 row-major) and b.
    Fixed { a: [f64; 9], b: [f64; 3] },
}

/// A model ready for the loop: everything is computed off the loop.
pub struct Prepared {
    pub reproducer: Reproducer,
    pub version: u64,
    /// D and U.
    pub out_dim: usize,
    pub input_dim: usize,
    /// The model's input: its kind, phase constants and training range (the clamp).
    pub input: InputSpec,
    /// The pose source of each of the model's frames.
    pub sources: [FrameSource; MAX_FRAMES],
    pub frames: usize,
    /// For task-variable input: the frame whose `b` is the input.
    pub input_frame: Option<usize>,
    /// The skill selection it was prepared for (`Inputs::generation`): the loop drops a model
    /// of an earlier one.
    pub generation: u64,
    /// Skill time of the motion's end (`input::motion_end`, computed off the loop), if it has
    /// one: from there the state is `Done`.
    pub end_t: Option<f64>,
}

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreConfig {
    /// The effector this skill drives.
    pub effector: usize,
    /// The joint side's period: how far ahead of the measured state a command's input is
    /// (times the time scale), and the lateness threshold of the loop statistics.
    pub period_ns: u64,
    /// A streamed frame older than this is stale (its last pose is kept).
    pub max_frame_age_ns: u64,
    /// What a stale frame does while running.
    pub on_stale: OnStale,
    /// One telemetry record every this many ticks.
    pub telemetry_every: u64,
}

/// The skill's clock, driven by the joint side's timestamps: the skill time of the state being
/// answered, 0 at the state after a reset (and at the first state ever), advancing by each
/// state-to-state interval times the rate the previous command looked ahead with (the time
/// scale while running, 0 while paused).
///
/// Time is counted in whole nanoseconds since the last reset or change of rate and read in
/// periods, `t = anchor + (ns / period) period_s rate`: after k whole periods at a steady rate
/// the clock reads `k * period_s`, the offline grid `n dt` bit for bit (a sum of k rounded
/// steps would be off by 1e-14 s after a second, and variable stiffness turns an input error
/// of one ulp into 1e-9 in K^P: the moment-matched covariance loses digits to cancellation).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SkillClock {
    /// Skill time at the last reset or change of rate.
    anchor_t: f64,
    /// Joint-side nanoseconds counted since then.
    since_anchor_ns: u64,
    /// Skill seconds per joint-side second that the last command looked ahead with.
    rate: f64,
    t: f64,
}

impl SkillClock {
    /// Longest state-to-state interval the clock advances by (a stalled joint side does not
    /// make the skill jump ahead).
    pub const MAX_INTERVAL_NS: u64 = 20_000_000;

    /// Moves to a new state, `interval_ns` after the previous one; returns the skill time the
    /// command for it is computed at, `t + period * rate`: the time of the state that command
    /// will produce (the input-timing convention of `skillspring_model::input`).
    ///
    /// The interval is counted at the rate the previous command looked ahead with, so the
    /// state a command produced gets the time that command was computed at, and a paused or
    /// restarted skill neither loses nor gains time.
    pub fn advance(
        &mut self,
        interval_ns: u64,
        reset: bool,
        running: bool,
        time_scale: f64,
        period_ns: u64,
    ) -> f64 {
        if reset {
            (self.anchor_t, self.since_anchor_ns) = (0.0, 0);
        } else {
            self.since_anchor_ns += interval_ns.min(Self::MAX_INTERVAL_NS);
        }
        let period_ns = period_ns.max(1);
        let period_s = period_ns as f64 / 1e9;
        let seconds = |ns: u64| ns as f64 / period_ns as f64 * period_s;
        self.t = self.anchor_t + seconds(self.since_anchor_ns) * self.rate;
        let rate = if running { time_scale } else { 0.0 };
        if rate != self.rate {
            (self.anchor_t, self.since_anchor_ns, self.rate) = (self.t, 0, rate);
        }
        self.anchor_t + seconds(self.since_anchor_ns + period_ns) * self.rate
    }

    /// Skill time of the state last passed to [`SkillClock::advance`] (s).
    pub fn t(&self) -> f64 {
        self.t
    }
}

/// Why a tick has no command to send (the loop then holds: [`answer`]). Plain data: making
/// and dropping one allocates nothing.
#[derive(Debug, thiserror::Error)]
pub enum TickError {
    /// The model could not evaluate eq. 1 at this state (a non-finite measured position or
    /// velocity, a degenerate product of Gaussians in this situation).
    #[error("the model's tick failed: {0}")]
    Model(#[from] ReproducerError),
}

/// The loop's state between ticks.
pub struct Core {
    config: CoreConfig,
    current: Option<Box<Prepared>>,
    clock: SkillClock,
    /// The lifecycle state of the last tick.
    state: ReproducerState,
    /// The skill time the last command was computed for: the time of the state it produced,
    /// the one being answered now.
    last_command_t: f64,
    /// The motion reached its end since the last reset or model: it stays at its end (a
    /// joint-side interval shorter than a period must not bring back one tick of `Running`).
    ended: bool,
    last_state_ns: u64,
    reset_seen: u64,
    generation: u64,
    pose_seen: [u64; MAX_FRAMES],
    /// A good pose of this selection was applied from the slot since the model was taken.
    pose_good: [bool; MAX_FRAMES],
    pose_received_ns: [u64; MAX_FRAMES],
    /// When frame j, bound to an effector, last had a good measured pose (0: not yet).
    effector_posed_ns: [u64; MAX_FRAMES],
    pose: [f64; POSE_WORDS],
    cmd_seq: u64,
    ticks: u64,
    record: TelemetryRecord,
    u: [f64; 3],
    /// Position of the task-variable input frame, as last seen.
    task_input: [f64; 3],
    row_major: [f64; 9],
}

/// Rotation matrix (row-major) of a measured quaternion `[x, y, z, w]`, normalised by
/// [`quat::normalised`] (the zero quaternion is the identity); one it refuses gives NaN,
/// which the frame refuses in turn.
pub fn rotation_of(q: &[f64; 4]) -> [f64; 9] {
    quat::normalised(*q).map_or([f64::NAN; 9], quat::rotation_matrix)
}

/// What the frame refresh of one tick found.
struct FramesSeen {
    /// Bit j: frame j's latest pose is older than the configured age.
    stale: u64,
    /// Every streamed and effector frame has a good pose.
    all_posed: bool,
}

impl Core {
    pub fn new(config: CoreConfig) -> Self {
        Core {
            config,
            current: None,
            clock: SkillClock::default(),
            state: ReproducerState::Idle,
            last_command_t: 0.0,
            ended: false,
            last_state_ns: 0,
            reset_seen: 0,
            generation: 0,
            pose_seen: [0; MAX_FRAMES],
            pose_good: [false; MAX_FRAMES],
            pose_received_ns: [0; MAX_FRAMES],
            effector_posed_ns: [0; MAX_FRAMES],
            pose: [0.0; POSE_WORDS],
            cmd_seq: 0,
            ticks: 0,
            record: TelemetryRecord::default(),
            u: [0.0; 3],
            task_input: [0.0; 3],
            row_major: [0.0; 9],
        }
    }

    /// The lifecycle state of the last tick.
    pub fn state(&self) -> ReproducerState {
        self.state
    }

    /// Sets frame j of the current model from a 3 x 3 A and 3-vector b, cut to D; `false`
    /// (and the frame keeps its last good pose) when A is not finite or not invertible.
    /// Streamed poses were checked when they arrived (`prepare::pose_words`): this is what
    /// stands between the loop and a pose that got into a slot some other way, or an effector's.
    fn set_frame(
        p: &mut Prepared,
        row_major: &mut [f64; 9],
        j: usize,
        a: &[f64],
        b: &[f64],
    ) -> bool {
        let d = p.out_dim;
        for r in 0..d {
            for c in 0..d {
                row_major[r * d + c] = a[r * 3 + c];
            }
        }
        p.reproducer
            .set_frame_rows(j, &row_major[..d * d], &b[..d])
            .is_ok()
    }

    /// Takes a new model if one waits and the previous one can be handed back without
    /// freeing; sets its fixed frames. Returns whether a model was taken.
    fn take_model(&mut self, shared: &Shared) -> bool {
        if !shared.retired.is_empty() {
            return false;
        }
        let Some(new) = shared.models.take() else {
            return false;
        };
        if let Some(old) = self.current.replace(new) {
            // The retired slot was empty a moment ago and only this thread fills it.
            let _ = shared.retired.try_put(old);
        }
        self.pose_seen = [0; MAX_FRAMES];
        self.pose_good = [false; MAX_FRAMES];
        self.effector_posed_ns = [0; MAX_FRAMES];
        if let Some(p) = self.current.as_deref_mut() {
            shared.status.set_version(p.version);
            for j in 0..p.frames {
                if let FrameSource::Fixed { a, b } = p.sources[j] {
                    if !Self::set_frame(p, &mut self.row_major, j, &a, &b) {
                        shared.status.count_refused_frame();
                    } else if p.input_frame == Some(j) {
                        self.task_input = b;
                    }
                }
            }
        }
        true
    }

    /// After a SelectSkill: the model of the earlier selection goes back (when the retired slot
    /// is free; until then it is not run). Returns whether the selection changed this tick.
    fn follow_selection(&mut self, shared: &Shared) -> bool {
        let generation = shared.inputs.generation();
        let changed = generation != self.generation;
        self.generation = generation;
        let outdated = self
            .current
            .as_ref()
            .is_some_and(|p| p.generation != generation);
        if outdated && shared.retired.is_empty() {
            if let Some(old) = self.current.take() {
                let _ = shared.retired.try_put(old);
                shared.status.set_version(0);
            }
        }
        changed
    }

    /// Refreshes the current model's frames that changed: streamed poses of this selection
    /// from their slots, effector poses from `state`; refused poses are counted and the frame
    /// keeps its last good one (and its age).
    fn refresh_frames(
        &mut self,
        p: &mut Prepared,
        shared: &Shared,
        state: &RobotState,
        now_ns: u64,
    ) -> FramesSeen {
        let mut seen = FramesSeen {
            stale: 0,
            all_posed: true,
        };
        for j in 0..p.frames {
            match p.sources[j] {
                FrameSource::Stream { slot } => {
                    if let Some(v) =
                        shared.poses[slot].read_if_newer(self.pose_seen[slot], &mut self.pose)
                    {
                        self.pose_seen[slot] = v;
                        // A pose left in the slot by an earlier selection is not this frame's.
                        let this_selection = self.pose[13] as u64 == p.generation;
                        let (a, b) = self.pose.split_at(9);
                        if this_selection && Self::set_frame(p, &mut self.row_major, j, a, &b[..3])
                        {
                            self.pose_good[slot] = true;
                            self.pose_received_ns[slot] = self.pose[12] as u64;
                            if p.input_frame == Some(j) {
                                self.task_input.copy_from_slice(&b[..3]);
                            }
                        } else if this_selection {
                            shared.status.count_refused_frame();
                        }
                    }
                    seen.all_posed &= self.pose_good[slot];
                    let posed = if self.pose_good[slot] {
                        self.pose_received_ns[slot]
                    } else {
                        0
                    };
                    shared.status.set_posed(j, posed);
                    // Capture times are on this host's monotonic clock (`prepare::pose_words`).
                    if !self.pose_good[slot]
                        || now_ns.saturating_sub(self.pose_received_ns[slot])
                            > self.config.max_frame_age_ns
                    {
                        seen.stale |= 1 << j;
                    }
                }
                FrameSource::Effector { effector } => {
                    let s = &state.effectors[effector.min(MAX_EFFECTORS - 1)];
                    let a = rotation_of(&s.orientation);
                    if Self::set_frame(p, &mut self.row_major, j, &a, &s.position) {
                        self.effector_posed_ns[j] = now_ns;
                        if p.input_frame == Some(j) {
                            self.task_input = s.position;
                        }
                    } else {
                        shared.status.count_refused_frame();
                    }
                    // A refused reading keeps the last good one, which ages like a stream's.
                    let posed = self.effector_posed_ns[j];
                    shared.status.set_posed(j, posed);
                    seen.all_posed &= posed != 0;
                    if posed == 0 || now_ns.saturating_sub(posed) > self.config.max_frame_age_ns {
                        seen.stale |= 1 << j;
                    }
                }
                FrameSource::Fixed { .. } => {}
            }
        }
        seen
    }

    /// What the loop sees at this tick, for `lifecycle::next`: the model (if it is this
    /// selection's), the operator's flags, the frames, and where the clock is (the time of the
    /// state being answered, 0 after a reset).
    fn situation(
        &self,
        shared: &Shared,
        model: Option<&Prepared>,
        frames: &FramesSeen,
        reset_now: bool,
    ) -> Situation {
        let end_t = model.and_then(|p| p.end_t);
        Situation {
            has_model: model.is_some(),
            started: shared.inputs.running(),
            operator_stopped: shared.inputs.operator_stopped(),
            frames_seen: frames.all_posed,
            frames_stale: frames.stale != 0,
            motion_begun: !reset_now && self.last_command_t > 0.0,
            at_end: !reset_now && end_t.is_some_and(|end| self.ended || self.last_command_t >= end),
        }
    }

    /// One tick for `state`, received at `now_ns`; writes the answer into `cmd`. The command
    /// drives the robot in `Running` and `Done` and holds (`COMMAND_HOLD`, no acceleration) in
    /// every other state; on an error `cmd` has the header (sequence numbers, the state
    /// answered, effector count), for the caller to send as a hold.
    pub fn step(
        &mut self,
        shared: &Shared,
        state: &RobotState,
        now_ns: u64,
        cmd: &mut Command,
    ) -> Result<(), TickError> {
        let (reset, reset_now) = self.follow_inputs(shared);
        // Frames first: the state depends on their freshness.
        // Moved out and back (a pointer, nothing freed here); an earlier selection's model
        // waiting to be retired is not run.
        let mut current = self.current.take();
        let usable = current
            .as_ref()
            .is_some_and(|p| p.generation == self.generation);
        let mut model = current.as_deref_mut().filter(|_| usable);
        let frames = match model.as_deref_mut() {
            Some(p) => self.refresh_frames(p, shared, state, now_ns),
            None => FramesSeen {
                stale: 0,
                all_posed: false,
            },
        };
        self.decide(shared, model.as_deref(), &frames, reset_now);
        let command_t = self.advance_clock(shared, state, reset_now);
        shared
            .status
            .publish(self.state, self.clock.t(), frames.stale);
        shared.status.apply_reset(reset);
        self.header(state, frames.stale, cmd);
        shared.status.set_ticks(self.ticks);
        let result = match model {
            Some(p) => self.drive(p, state, command_t, frames.stale, cmd, shared),
            None => {
                self.publish_idle(state, shared);
                Ok(())
            }
        };
        self.current = current;
        result
    }

    /// Takes what came from off the loop: a new model, a new skill selection, a reset (a skill
    /// switch also starts from the motion's start). Returns the last reset asked for and
    /// whether this tick resets.
    fn follow_inputs(&mut self, shared: &Shared) -> (u64, bool) {
        let taken = self.take_model(shared);
        let selected = self.follow_selection(shared);
        let reset = shared.inputs.reset();
        let reset_now = reset != self.reset_seen || selected;
        self.reset_seen = reset;
        // A new model has an end of its own; a reset starts the motion again.
        self.ended &= !(taken || reset_now);
        (reset, reset_now)
    }

    /// The lifecycle state of this tick (`lifecycle::next`); a change goes into the ring of
    /// transitions.
    fn decide(
        &mut self,
        shared: &Shared,
        model: Option<&Prepared>,
        frames: &FramesSeen,
        reset_now: bool,
    ) {
        let situation = self.situation(shared, model, frames, reset_now);
        let before = self.state;
        self.state = next(&situation, self.config.on_stale);
        self.ended |= self.state == ReproducerState::Done;
        if self.state != before {
            // A plain copy into a fixed ring: nothing allocated, nothing logged here.
            shared.transitions.push(Transition {
                from: before,
                to: self.state,
                t: self.clock.t(),
                model_version: model.map_or(0, |p| p.version),
                stale: frames.stale,
            });
        }
    }

    /// The skill's clock follows the joint side's timestamps, scaled, while the state runs;
    /// returns the command's input time, one period ahead of the state (module doc).
    fn advance_clock(&mut self, shared: &Shared, state: &RobotState, reset_now: bool) -> f64 {
        let interval_ns = if self.last_state_ns == 0 {
            0
        } else {
            state.timestamp_ns.saturating_sub(self.last_state_ns)
        };
        self.last_state_ns = state.timestamp_ns;
        let command_t = self.clock.advance(
            interval_ns,
            reset_now,
            self.state.advances_clock(),
            shared.inputs.time_scale(),
            self.config.period_ns,
        );
        self.last_command_t = command_t;
        command_t
    }

    /// The command's header, a hold until `drive` says otherwise; counts the tick.
    fn header(&mut self, state: &RobotState, stale: u64, cmd: &mut Command) {
        *cmd = Command {
            seq: self.cmd_seq,
            state_seq: state.seq,
            state_timestamp_ns: state.timestamp_ns,
            sent_ns: 0,
            effector_count: state.effector_count,
            flags: COMMAND_HOLD,
            // The layout, no orientation (`COMMAND_ORIENTATION` unset), no effector's numbers.
            ..Command::default()
        };
        if stale != 0 {
            cmd.flags |= COMMAND_STALE_FRAME;
        }
        self.cmd_seq += 1;
        self.ticks += 1;
    }

    /// The model's tick at `command_t` from the measured state, into `cmd` (driving or, in a
    /// holding state, the numbers without acceleration), and the telemetry record.
    fn drive(
        &mut self,
        p: &mut Prepared,
        state: &RobotState,
        command_t: f64,
        stale: u64,
        cmd: &mut Command,
        shared: &Shared,
    ) -> Result<(), TickError> {
        let e = self.config.effector.min(MAX_EFFECTORS - 1);
        let (d, ud) = (p.out_dim, p.input_dim);
        // Task variables: the input frame's position, taken when the frame was refreshed.
        input_at(
            &p.input,
            command_t,
            &self.task_input[..ud],
            &mut self.u[..ud],
        );
        let s = &state.effectors[e];
        // The relevance is telemetry's, not the command's: computed on its ticks only.
        let reported = self.ticks % self.config.telemetry_every.max(1) == 0;
        p.reproducer.set_relevance(reported);
        let (u, x, dx) = (&self.u[..ud], &s.position[..d], &s.velocity[..d]);
        if p.reproducer.has_orientation() {
            let q = s.orientation;
            p.reproducer
                .tick_oriented(u, x, dx, q, s.angular_velocity)?;
        } else {
            p.reproducer.tick(u, x, dx)?;
        }
        let (c, orientation) = p.reproducer.last();
        let drives = self.state.drives();
        if drives {
            cmd.flags = (cmd.flags & !COMMAND_HOLD) | COMMAND_ACTIVE;
            damp_undriven(cmd, state, e, d);
        }
        let out = &mut cmd.effectors[e];
        for r in 0..d {
            out.acceleration[r] = if drives { c.ddx[r] } else { 0.0 };
            out.attractor[r] = c.attractor[r];
            for k in 0..d {
                out.stiffness[r * 3 + k] = c.kp[(r, k)];
                out.damping[r * 3 + k] = c.kv[(r, k)];
            }
        }
        if let Some(o) = orientation {
            command_orientation(cmd, e, o, drives);
        }

        if reported {
            let r = &mut self.record;
            r.state = self.state;
            r.state_seq = state.seq;
            r.model_version = p.version;
            r.t = self.clock.t();
            (r.d, r.u_dim, r.p) = (d, ud, p.frames);
            r.input[..ud].copy_from_slice(&self.u[..ud]);
            for i in 0..d {
                r.attractor[i] = c.attractor[i];
                r.x[i] = s.position[i];
                for k in 0..d {
                    r.attractor_cov[i * d + k] = c.attractor_cov[(i, k)];
                    r.stiffness[i * d + k] = c.kp[(i, k)];
                }
            }
            r.relevance[..p.frames].copy_from_slice(&c.relevance.as_slice()[..p.frames]);
            for j in 0..p.frames {
                for k in 0..d {
                    r.relevance_axes[j * d + k] = c.relevance_axes[(j, k)];
                }
            }
            r.stale = stale;
            r.set_orientation(s.orientation, orientation);
            shared.telemetry.push(*r);
        }
        Ok(())
    }

    /// Telemetry without a model: the state and the clock, no numbers (D = 0).
    fn publish_idle(&mut self, state: &RobotState, shared: &Shared) {
        if self.ticks % self.config.telemetry_every.max(1) == 0 {
            self.record = TelemetryRecord {
                state: self.state,
                state_seq: state.seq,
                t: self.clock.t(),
                ..TelemetryRecord::default()
            };
            shared.telemetry.push(self.record);
        }
    }
}

/// The command answering `state`: the core's, or, when its tick fails, `COMMAND_HOLD` with
/// no acceleration (the joint side decelerates to rest and says `STATE_HOLDING`), counted in
/// the status's `tick_errors`. Never a silent all-zero command: a failed tick is a hold, asked
/// for in the very period it happens instead of after the joint side's watchdog. Lock- and
/// allocation-free.
pub fn answer(
    core: &mut Core,
    shared: &Shared,
    state: &RobotState,
    now_ns: u64,
    command: &mut Command,
) {
    if core.step(shared, state, now_ns, command).is_err() {
        // The header (sequence numbers, the state answered, effector count) is the step's.
        command.flags = COMMAND_HOLD;
        command.effectors = [EffectorCommand::default(); MAX_EFFECTORS];
        shared.status.count_tick_error();
    }
}

/// The orientation half of effector `e`'s command (docs/method.md, item 12): the attractor
/// q̂, the rotational gains, and, while driving, the angular acceleration with
/// `COMMAND_ORIENTATION` (without it the joint side leaves the wrist to its script).
fn command_orientation(cmd: &mut Command, e: usize, o: &OrientationCommand, drives: bool) {
    let out = &mut cmd.effectors[e];
    out.orientation_attractor = o.attractor;
    out.angular_acceleration = if drives {
        o.angular_acceleration
    } else {
        [0.0; 3]
    };
    for r in 0..3 {
        for k in 0..3 {
            out.orientation_stiffness[r * 3 + k] = o.kp[(r, k)];
            out.orientation_damping[r * 3 + k] = o.kv[(r, k)];
        }
    }
    if drives {
        cmd.flags |= COMMAND_ORIENTATION;
    }
}

/// Damps the axes of effector `driven` beyond the skill's D (`UNDRIVEN_DAMPING`).
// `r` is one axis of the acceleration, the damping's diagonal and the velocity alike.
#[allow(clippy::needless_range_loop)]
fn damp_undriven(cmd: &mut Command, state: &RobotState, driven: usize, d: usize) {
    let (out, v) = (
        &mut cmd.effectors[driven],
        &state.effectors[driven].velocity,
    );
    for r in d..3 {
        out.acceleration[r] = -UNDRIVEN_DAMPING * v[r];
        out.damping[r * 3 + r] = UNDRIVEN_DAMPING;
    }
}

#[cfg(test)]
mod tests;
