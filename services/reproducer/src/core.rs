//! One control tick, as a small state machine the real-time thread drives: take a new model
//! if one is waiting, advance the skill's clock, refresh the frames that changed, run the
//! model's `Reproducer::tick` (GMR, gains, eq. 1) from the measured state, and fill the
//! command. No allocation, no lock, no logging, no await (tests/loop_alloc.rs counts).
//!
//! Input timing is `skill reproduce`'s (`skillspring_model::input`): the state measured at
//! skill time `tau` is answered with the input for `tau + dt`, dt = the joint side's period
//! times the time scale, i.e. the time of the state the command produces (pbdlib's
//! `t_n = n dt` for the step from `x_{n-1}` to `x_n`). Fed the states of an offline
//! reproduction, the loop's commands equal its rows (tests/online_offline.rs).
//!
//! Budget: the tick's own compute is a few microseconds (see `skill bench`); the rest of the
//! 1 ms period is the joint side's.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use skillspring_model::input::input_at;
use skillspring_model::reproducer::ReproducerError;
use skillspring_model::Reproducer;
use skillspring_proto::shm::{
    Command, RobotState, COMMAND_ACTIVE, COMMAND_STALE_FRAME, MAX_EFFECTORS,
};
use skillspring_proto::InputSpec;

use crate::handover::{Mailbox, PoseSlot, Ring, POSE_WORDS};

/// Frames a reproducer follows at most (slots for zenoh-streamed poses).
pub const MAX_FRAMES: usize = 8;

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
}

/// One downsampled snapshot of the loop, for telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryRecord {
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
    pub stale: u64,
}

impl Default for TelemetryRecord {
    fn default() -> Self {
        TelemetryRecord {
            state_seq: 0,
            model_version: 0,
            t: 0.0,
            d: 0,
            u_dim: 0,
            p: 0,
            input: [0.0; 3],
            attractor: [0.0; 3],
            attractor_cov: [0.0; 9],
            stiffness: [0.0; 9],
            x: [0.0; 3],
            relevance: [0.0; MAX_FRAMES],
            stale: 0,
        }
    }
}

/// What the loop shares with the threads around it, all lock-free.
pub struct Shared {
    /// New models in; replaced ones handed back to be freed off the loop.
    pub models: Mailbox<Prepared>,
    pub retired: Mailbox<Prepared>,
    pub poses: [PoseSlot; MAX_FRAMES],
    pub running: AtomicBool,
    /// Bumped to ask for a reset: the next state is the motion's start (skill time 0).
    pub reset: AtomicU64,
    /// The last reset the loop has applied (and published the status of).
    pub reset_applied: AtomicU64,
    /// f64 bits.
    pub time_scale: AtomicU64,
    pub stop: AtomicBool,
    // Status, written by the loop.
    pub status_t: AtomicU64,
    pub status_ticks: AtomicU64,
    pub status_version: AtomicU64,
    pub status_stale: AtomicU64,
    /// Frame poses the loop could not apply and skipped, keeping the frame's last good pose: a
    /// non-finite or singular `A` in a pose slot, an effector pose with a non-finite number.
    pub frames_refused: AtomicU64,
    /// Ticks that failed (`Core::step` returned an error) and were answered with
    /// `COMMAND_HOLD` (`rt::answer`).
    pub tick_errors: AtomicU64,
    pub telemetry: Ring<TelemetryRecord, 256>,
}

impl Default for Shared {
    fn default() -> Self {
        Shared {
            models: Mailbox::default(),
            retired: Mailbox::default(),
            poses: std::array::from_fn(|_| PoseSlot::default()),
            running: AtomicBool::new(false),
            reset: AtomicU64::new(0),
            reset_applied: AtomicU64::new(0),
            time_scale: AtomicU64::new(1f64.to_bits()),
            stop: AtomicBool::new(false),
            status_t: AtomicU64::new(0),
            status_ticks: AtomicU64::new(0),
            status_version: AtomicU64::new(0),
            status_stale: AtomicU64::new(0),
            frames_refused: AtomicU64::new(0),
            tick_errors: AtomicU64::new(0),
            telemetry: Ring::new(TelemetryRecord::default()),
        }
    }
}

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreConfig {
    /// The effector this skill drives.
    pub effector: usize,
    /// The joint side's period: how far ahead of the measured state a command's input is
    /// (times the time scale), and the lateness threshold of the loop statistics.
    pub period_ns: u64,
    /// A streamed frame older than this is flagged stale (its last pose is held).
    pub max_frame_age_ns: u64,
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

/// Why a tick has no command to send (the loop then holds: `rt::answer`). Plain data: making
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
    last_state_ns: u64,
    reset_seen: u64,
    pose_seen: [u64; MAX_FRAMES],
    pose_received_ns: [u64; MAX_FRAMES],
    pose: [f64; POSE_WORDS],
    cmd_seq: u64,
    ticks: u64,
    record: TelemetryRecord,
    u: [f64; 3],
    /// Position of the task-variable input frame, as last seen.
    task_input: [f64; 3],
    row_major: [f64; 9],
}

/// Rotation matrix (row-major) of a quaternion `[x, y, z, w]`, normalised first; the zero
/// quaternion (an orientation not filled in) is the identity, and a non-finite one gives NaN,
/// which the frame refuses.
pub fn rotation_of(q: &[f64; 4]) -> [f64; 9] {
    let [x, y, z, w] = *q;
    let n = (x * x + y * y + z * z + w * w).sqrt();
    if !n.is_finite() {
        return [f64::NAN; 9];
    }
    let (x, y, z, w) = if n > 0.0 {
        (x / n, y / n, z / n, w / n)
    } else {
        (0.0, 0.0, 0.0, 1.0)
    };
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

impl Core {
    pub fn new(config: CoreConfig) -> Self {
        Core {
            config,
            current: None,
            clock: SkillClock::default(),
            last_state_ns: 0,
            reset_seen: 0,
            pose_seen: [0; MAX_FRAMES],
            pose_received_ns: [0; MAX_FRAMES],
            pose: [0.0; POSE_WORDS],
            cmd_seq: 0,
            ticks: 0,
            record: TelemetryRecord::default(),
            u: [0.0; 3],
            task_input: [0.0; 3],
            row_major: [0.0; 9],
        }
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

    /// One tick for `state`, received at `now_ns`; writes the answer into `cmd`. Without a
    /// model the answer drives nothing (no flag); on an error `cmd` has the header (sequence
    /// numbers, the state answered, effector count) and no acceleration, for the caller to send
    /// as a hold.
    pub fn step(
        &mut self,
        shared: &Shared,
        state: &RobotState,
        now_ns: u64,
        cmd: &mut Command,
    ) -> Result<(), TickError> {
        // A new model, if one waits and the previous one can be handed back without freeing.
        if shared.retired.is_empty() {
            if let Some(new) = shared.models.take() {
                shared.status_version.store(new.version, Ordering::Relaxed);
                if let Some(old) = self.current.replace(new) {
                    // The retired slot was empty a moment ago and only this thread fills it.
                    let _ = shared.retired.try_put(old);
                }
                self.pose_seen = [0; MAX_FRAMES];
                if let Some(p) = self.current.as_deref_mut() {
                    for j in 0..p.frames {
                        if let FrameSource::Fixed { a, b } = p.sources[j] {
                            if !Self::set_frame(p, &mut self.row_major, j, &a, &b) {
                                shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                            } else if p.input_frame == Some(j) {
                                self.task_input = b;
                            }
                        }
                    }
                }
            }
        }
        // The skill's clock follows the joint side's timestamps, scaled; the command's input is
        // one period ahead of the state (module doc).
        let reset = shared.reset.load(Ordering::Relaxed);
        let reset_now = reset != self.reset_seen;
        if reset_now {
            self.reset_seen = reset;
        }
        let interval_ns = if self.last_state_ns == 0 {
            0
        } else {
            state.timestamp_ns.saturating_sub(self.last_state_ns)
        };
        self.last_state_ns = state.timestamp_ns;
        let running = shared.running.load(Ordering::Relaxed);
        let command_t = self.clock.advance(
            interval_ns,
            reset_now,
            running,
            f64::from_bits(shared.time_scale.load(Ordering::Relaxed)),
            self.config.period_ns,
        );
        shared
            .status_t
            .store(self.clock.t().to_bits(), Ordering::Relaxed);
        if reset_now {
            // Release: a control reply that sees the reset applied also sees its clock.
            shared
                .reset_applied
                .store(self.reset_seen, Ordering::Release);
        }

        *cmd = Command {
            seq: self.cmd_seq,
            state_seq: state.seq,
            state_timestamp_ns: state.timestamp_ns,
            sent_ns: 0,
            effector_count: state.effector_count,
            flags: 0,
            effectors: Default::default(),
        };
        self.cmd_seq += 1;
        self.ticks += 1;
        shared.status_ticks.store(self.ticks, Ordering::Relaxed);
        let e = self.config.effector.min(MAX_EFFECTORS - 1);
        let Some(p) = self.current.as_deref_mut() else {
            return Ok(());
        };

        let mut stale = 0u64;
        for j in 0..p.frames {
            match p.sources[j] {
                FrameSource::Stream { slot } => {
                    if let Some(v) =
                        shared.poses[slot].read_if_newer(self.pose_seen[slot], &mut self.pose)
                    {
                        // Read once either way; a refused pose leaves the last good one (and
                        // its age: the frame goes stale if no good pose follows).
                        self.pose_seen[slot] = v;
                        let (a, b) = self.pose.split_at(9);
                        if Self::set_frame(p, &mut self.row_major, j, a, &b[..3]) {
                            self.pose_received_ns[slot] = self.pose[12] as u64;
                            if p.input_frame == Some(j) {
                                self.task_input.copy_from_slice(&b[..3]);
                            }
                        } else {
                            shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    if self.pose_seen[slot] == 0
                        || now_ns.saturating_sub(self.pose_received_ns[slot])
                            > self.config.max_frame_age_ns
                    {
                        stale |= 1 << j;
                    }
                }
                FrameSource::Effector { effector } => {
                    let s = &state.effectors[effector.min(MAX_EFFECTORS - 1)];
                    let a = rotation_of(&s.orientation);
                    if !Self::set_frame(p, &mut self.row_major, j, &a, &s.position) {
                        shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                    } else if p.input_frame == Some(j) {
                        self.task_input = s.position;
                    }
                }
                FrameSource::Fixed { .. } => {}
            }
        }
        shared.status_stale.store(stale, Ordering::Relaxed);

        let (d, ud) = (p.out_dim, p.input_dim);
        // Task variables: the input frame's position, taken when the frame was refreshed above.
        input_at(
            &p.input,
            command_t,
            &self.task_input[..ud],
            &mut self.u[..ud],
        );
        let s = &state.effectors[e];
        let c = p
            .reproducer
            .tick(&self.u[..ud], &s.position[..d], &s.velocity[..d])?;
        let out = &mut cmd.effectors[e];
        for r in 0..d {
            out.acceleration[r] = c.ddx[r];
            out.attractor[r] = c.attractor[r];
            for k in 0..d {
                out.stiffness[r * 3 + k] = c.kp[(r, k)];
                out.damping[r * 3 + k] = c.kv[(r, k)];
            }
        }
        cmd.flags = if running || self.clock.t() > 0.0 {
            COMMAND_ACTIVE
        } else {
            0
        };
        if stale != 0 {
            cmd.flags |= COMMAND_STALE_FRAME;
        }

        if self.ticks % self.config.telemetry_every.max(1) == 0 {
            let r = &mut self.record;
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
            r.stale = stale;
            shared.telemetry.push(*r);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 1_000_000;

    /// Commands' input times for a run of states one period apart; `running[k]` is the flag
    /// the loop sees at state k.
    fn command_times(clock: &mut SkillClock, running: &[bool], scale: f64) -> Vec<f64> {
        running
            .iter()
            .map(|&r| clock.advance(PERIOD, false, r, scale, PERIOD))
            .collect()
    }

    #[test]
    fn a_command_is_computed_for_the_time_of_the_state_it_produces() {
        let mut clock = SkillClock::default();
        // The first state ever (no interval yet) is the motion's start.
        assert_eq!(clock.advance(0, false, true, 1.0, PERIOD), 0.001);
        assert_eq!(clock.t(), 0.0);
        let times = command_times(&mut clock, &[true; 1999], 1.0);
        // The offline grid t_n = n dt, n = 2..2000, bit for bit.
        for (k, t) in times.iter().enumerate() {
            assert_eq!(*t, (k + 2) as f64 * 0.001, "command {}", k + 1);
        }
        assert_eq!(clock.t(), 1999.0 * 0.001);
    }

    #[test]
    fn pausing_and_resuming_neither_loses_nor_gains_skill_time() {
        let mut clock = SkillClock::default();
        clock.advance(0, false, true, 1.0, PERIOD);
        let mut running = vec![true; 4];
        running.extend([false; 3]);
        running.extend([true; 3]);
        let times = command_times(&mut clock, &running, 1.0);
        let ms = |n: f64| n * 0.001;
        // Commands 1-4 look ahead (2..5 ms); paused, the state the last one produced (5 ms)
        // holds; resumed, they step on from there.
        assert_eq!(
            times,
            [2.0, 3.0, 4.0, 5.0, 5.0, 5.0, 5.0, 6.0, 7.0, 8.0].map(ms)
        );
        assert_eq!(clock.t(), ms(7.0));
    }

    #[test]
    fn a_reset_makes_the_next_state_the_motions_start() {
        let mut clock = SkillClock::default();
        clock.advance(0, false, true, 1.0, PERIOD);
        command_times(&mut clock, &[true; 500], 1.0);
        // Reset while paused (the Reset control), then Start: the first state is at 0, its
        // command at one period, as offline from x0.
        assert_eq!(clock.advance(PERIOD, true, false, 1.0, PERIOD), 0.0);
        assert_eq!(clock.t(), 0.0);
        assert_eq!(clock.advance(PERIOD, false, false, 1.0, PERIOD), 0.0);
        assert_eq!(clock.advance(PERIOD, false, true, 1.0, PERIOD), 0.001);
        assert_eq!(clock.advance(PERIOD, false, true, 1.0, PERIOD), 0.002);
        // A reset while running: the state is at 0 and its command one period ahead.
        assert_eq!(clock.advance(PERIOD, true, true, 1.0, PERIOD), 0.001);
        assert_eq!(clock.t(), 0.0);
    }

    #[test]
    fn time_scale_and_stalls() {
        let mut clock = SkillClock::default();
        clock.advance(0, false, true, 0.5, PERIOD);
        let times = command_times(&mut clock, &[true; 3], 0.5);
        assert_eq!(times, [0.001, 0.0015, 0.002]);
        // A 50 ms gap in the states advances the skill by 20 ms at most.
        let t = clock.t();
        clock.advance(50 * PERIOD, false, true, 0.5, PERIOD);
        assert!(
            (clock.t() - (t + 0.5 * 0.020)).abs() < 1e-15,
            "{}",
            clock.t()
        );
    }
}
