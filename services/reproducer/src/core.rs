//! One control tick, as a small state machine the real-time thread drives: take a new model
//! if one is waiting, advance the skill's clock, refresh the frames that changed, run the
//! model's `Reproducer::tick` (GMR, gains, eq. 1) from the measured state, and fill the
//! command. No allocation, no lock, no logging, no await (tests/alloc.rs counts).
//!
//! Budget: the tick's own compute is a few microseconds (see `skill bench`); the rest of the
//! 1 ms period is the joint side's.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use skillspring_model::Reproducer;
use skillspring_proto::shm::{
    Command, RobotState, COMMAND_ACTIVE, COMMAND_STALE_FRAME, MAX_EFFECTORS,
};
use skillspring_proto::InputKind;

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
    pub input: InputKind,
    pub phase_alpha: f64,
    pub phase_tau: f64,
    pub input_min: [f64; 3],
    pub input_max: [f64; 3],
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
    /// Bumped to ask for a reset.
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
            telemetry: Ring::new(TelemetryRecord::default()),
        }
    }
}

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreConfig {
    /// The effector this skill drives.
    pub effector: usize,
    /// A streamed frame older than this is flagged stale (its last pose is held).
    pub max_frame_age_ns: u64,
    /// One telemetry record every this many ticks.
    pub telemetry_every: u64,
}

/// The loop's state between ticks.
pub struct Core {
    config: CoreConfig,
    current: Option<Box<Prepared>>,
    t: f64,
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

/// Rotation matrix (row-major) of a unit quaternion `[x, y, z, w]`.
pub fn rotation_of(q: &[f64; 4]) -> [f64; 9] {
    let [x, y, z, w] = *q;
    let n = (x * x + y * y + z * z + w * w).sqrt();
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
            t: 0.0,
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

    /// Sets frame j of the current model from a 3 x 3 A and 3-vector b, cut to D.
    fn set_frame(p: &mut Prepared, row_major: &mut [f64; 9], j: usize, a: &[f64], b: &[f64]) {
        let d = p.out_dim;
        for r in 0..d {
            for c in 0..d {
                row_major[r * d + c] = a[r * 3 + c];
            }
        }
        // Frames were validated when they arrived; a bad one is simply not applied.
        let _ = p.reproducer.set_frame_rows(j, &row_major[..d * d], &b[..d]);
    }

    /// One tick for `state`, received at `now_ns`; writes the answer into `cmd`.
    pub fn step(&mut self, shared: &Shared, state: &RobotState, now_ns: u64, cmd: &mut Command) {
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
                            Self::set_frame(p, &mut self.row_major, j, &a, &b);
                            if p.input_frame == Some(j) {
                                self.task_input = b;
                            }
                        }
                    }
                }
            }
        }
        // The skill's clock follows the joint side's timestamps, scaled.
        let reset = shared.reset.load(Ordering::Relaxed);
        let reset_now = reset != self.reset_seen;
        if reset_now {
            self.reset_seen = reset;
            self.t = 0.0;
        }
        let dt_ns = if self.last_state_ns == 0 {
            0
        } else {
            state
                .timestamp_ns
                .saturating_sub(self.last_state_ns)
                .min(20_000_000)
        };
        self.last_state_ns = state.timestamp_ns;
        if shared.running.load(Ordering::Relaxed) {
            self.t +=
                dt_ns as f64 * 1e-9 * f64::from_bits(shared.time_scale.load(Ordering::Relaxed));
        }
        shared.status_t.store(self.t.to_bits(), Ordering::Relaxed);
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
            return;
        };

        let mut stale = 0u64;
        for j in 0..p.frames {
            match p.sources[j] {
                FrameSource::Stream { slot } => {
                    if let Some(v) =
                        shared.poses[slot].read_if_newer(self.pose_seen[slot], &mut self.pose)
                    {
                        self.pose_seen[slot] = v;
                        self.pose_received_ns[slot] = self.pose[12] as u64;
                        let (a, b) = self.pose.split_at(9);
                        Self::set_frame(p, &mut self.row_major, j, a, &b[..3]);
                        if p.input_frame == Some(j) {
                            self.task_input.copy_from_slice(&b[..3]);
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
                    Self::set_frame(p, &mut self.row_major, j, &a, &s.position);
                    if p.input_frame == Some(j) {
                        self.task_input = s.position;
                    }
                }
                FrameSource::Fixed { .. } => {}
            }
        }
        shared.status_stale.store(stale, Ordering::Relaxed);

        let (d, ud) = (p.out_dim, p.input_dim);
        match p.input {
            InputKind::Time => self.u[0] = self.t,
            InputKind::Phase => self.u[0] = (-p.phase_alpha * self.t / p.phase_tau).exp(),
            // The input frame's position, taken when the frame was refreshed above.
            InputKind::Task => self.u[..ud].copy_from_slice(&self.task_input[..ud]),
        }
        for k in 0..ud {
            self.u[k] = self.u[k].clamp(p.input_min[k], p.input_max[k]);
        }
        let s = &state.effectors[e];
        let Ok(c) = p
            .reproducer
            .tick(&self.u[..ud], &s.position[..d], &s.velocity[..d])
        else {
            return;
        };
        let out = &mut cmd.effectors[e];
        for r in 0..d {
            out.acceleration[r] = c.ddx[r];
            out.attractor[r] = c.attractor[r];
            for k in 0..d {
                out.stiffness[r * 3 + k] = c.kp[(r, k)];
                out.damping[r * 3 + k] = c.kv[(r, k)];
            }
        }
        cmd.flags = if shared.running.load(Ordering::Relaxed) || self.t > 0.0 {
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
            r.t = self.t;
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
    }
}
