//! What the loop measures: plain counters and preallocated histograms it updates every period
//! (no allocation, no lock), a few atomics mirrored for the monitor thread, and the final
//! [`Statistics`] report (one JSON object on stdout and in `--stats`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use hdrhistogram::Histogram;

use crate::limits::Clamped;
use serde::Serialize;

/// A wake-up later than this after its deadline counts as late (us).
pub const LATE_WAKEUP_US: u64 = 100;

/// What the loop shares with the monitor thread while it runs (read to log transitions and
/// errors off the loop).
#[derive(Debug, Default)]
pub struct LoopStatus {
    /// The loop has set up its ports and is running.
    pub running: AtomicBool,
    /// The watchdog is holding the robot.
    pub holding: AtomicBool,
    /// Each effector is held (its board has no fresh driving command): the monitor looks at
    /// a held effector's board only.
    pub held: [AtomicBool; skillspring_proto::shm::MAX_EFFECTORS],
    /// Transitions from commanded to holding.
    pub hold_entries: AtomicU64,
    pub periods: AtomicU64,
    /// Commands refused (wrong effector count, non-finite numbers, a state not published yet),
    /// failed publications and notifications: logged by the monitor when they change.
    pub rejected_commands: AtomicU64,
    pub publish_errors: AtomicU64,
    pub notify_errors: AtomicU64,
    pub command_reattaches: AtomicU64,
    pub reattach_errors: AtomicU64,
    /// Why the plant faulted (`Plant::fault`: every effector held), set once by the loop.
    pub plant_fault: std::sync::OnceLock<&'static str>,
}

impl LoopStatus {
    pub fn load(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }
}

/// What the loop counts, one home for both sides: [`Counters`] holds them (plain integers: one
/// thread writes them, no allocation), [`Statistics`] reports them (one JSON key each).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// States published (one per period run).
    pub periods: u64,
    /// Wake-ups more than `late_threshold_us` ([`LATE_WAKEUP_US`]) after their deadline.
    pub late_wakeups: u64,
    /// Deadlines skipped because the loop woke a whole period or more late.
    pub skipped_periods: u64,
    /// Periods without a fresh command (each one held by the watchdog), the start-up ones
    /// before the reproducer's first command included.
    pub missed_commands: u64,
    /// Periods without a fresh command after the first fresh command (the reproducer
    /// attached): the ones a running reproducer missed, or held by a crash or restart.
    pub missed_after_attach: u64,
    /// Periods from the first fresh command on (that one's included): `missed_after_attach`'s
    /// denominator; 0 if no command came.
    pub periods_after_attach: u64,
    /// Distinct commands seen on the blackboard (several written within one period count once).
    pub commands_received: u64,
    pub rejected_commands: u64,
    /// Teach mode: periods a fresh ACTIVE command would have driven, not applied (the
    /// effectors follow pushes only); 0 without `--teach`.
    pub ignored_commands: u64,
    /// Watchdog trips: commanded -> holding.
    pub hold_entries: u64,
    /// Periods published with `STATE_HOLDING`.
    pub held_periods: u64,
    pub pushes: u64,
    pub publish_errors: u64,
    pub notify_errors: u64,
    /// Times the command reader moved to a replaced command board (after a reproducer crash).
    pub command_reattaches: u64,
    pub reattach_errors: u64,
    /// Periods whose command broke a limit and was clamped (published with `STATE_LIMITED`).
    pub limited_periods: u64,
    /// Of those, the periods that clamped the acceleration (`--max-acceleration`), the velocity
    /// (`--max-velocity`), the workspace (`--workspace-min`, `--workspace-max`).
    pub limited_acceleration: u64,
    pub limited_velocity: u64,
    pub limited_workspace: u64,
    /// Of those, the periods that clamped a wrist's angular acceleration
    /// (`--max-angular-acceleration`) or velocity (`--max-angular-velocity`).
    pub limited_angular_acceleration: u64,
    pub limited_angular_velocity: u64,
    /// A jointed plant's own limits (0 for point masses): periods with a joint torque at its
    /// limit, its rate at its limit, a joint braked before its position limit, a joint at
    /// its velocity limit.
    pub limited_torque: u64,
    pub limited_torque_rate: u64,
    pub limited_joint_position: u64,
    pub limited_joint_velocity: u64,
}

impl Counts {
    /// Counts one period's clamps.
    pub fn record_limits(&mut self, clamped: Clamped) {
        self.limited_periods += clamped.any() as u64;
        self.limited_acceleration += clamped.acceleration as u64;
        self.limited_velocity += clamped.velocity as u64;
        self.limited_workspace += clamped.workspace as u64;
        self.limited_angular_acceleration += clamped.angular_acceleration as u64;
        self.limited_angular_velocity += clamped.angular_velocity as u64;
        self.limited_torque += clamped.torque as u64;
        self.limited_torque_rate += clamped.torque_rate as u64;
        self.limited_joint_position += clamped.joint_position as u64;
        self.limited_joint_velocity += clamped.joint_velocity as u64;
    }
}

/// The loop's own measurements: its counts and its histograms.
#[derive(Debug)]
pub struct Counters {
    pub counts: Counts,
    /// Wake-up lateness after each deadline (ns).
    pub lateness_ns: Histogram<u64>,
    /// `Command::sent_ns - Command::state_timestamp_ns`: how long the reproducer took to answer
    /// a state (ns), for every command received.
    pub answer_ns: Histogram<u64>,
    /// The loop's work per period, from waking to the notification sent (ns).
    pub work_ns: Histogram<u64>,
}

impl Default for Counters {
    fn default() -> Self {
        Self::new()
    }
}

impl Counters {
    pub fn new() -> Self {
        // 1 ns .. 10 s at 3 significant digits: fixed size (no auto-resize), so recording never
        // allocates; larger values saturate.
        let histogram =
            || Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid histogram bounds");
        Counters {
            counts: Counts::default(),
            lateness_ns: histogram(),
            answer_ns: histogram(),
            work_ns: histogram(),
        }
    }
}

/// Percentiles of a histogram in microseconds.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Percentiles {
    pub count: u64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Option<Percentiles> {
        if h.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        Some(Percentiles {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        })
    }
}

/// One effector at the end of the run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FinalEffector {
    pub position: [f64; 3],
    pub velocity: [f64; 3],
}

/// The report printed at exit.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Statistics {
    pub robot: String,
    pub period_us: u64,
    pub watchdog: u64,
    /// Teach mode (`--teach`): commands were ignored, pushes alone moved the effectors.
    pub teach: bool,
    /// Wall time from the first deadline to the last wake-up (s).
    pub seconds: f64,
    /// The loop's counts, as top-level keys.
    #[serde(flatten)]
    pub counts: Counts,
    pub late_threshold_us: u64,
    pub worst_lateness_us: f64,
    pub lateness_us: Option<Percentiles>,
    /// The loop's work per period (wake-up to notification).
    pub work_us: Option<Percentiles>,
    /// Reproducer's answer time (state timestamp to command sent).
    pub answer_us: Option<Percentiles>,
    pub effectors: Vec<FinalEffector>,
    /// The plant's own figures (`Plant::report`; none for point masses), as top-level keys.
    #[serde(flatten)]
    pub plant: serde_json::Map<String, serde_json::Value>,
}

/// The counts read as the report's own fields (`stats.pushes`), as they stand in its JSON.
impl Statistics {
    pub fn new(
        robot: &str,
        period_us: u64,
        watchdog: u64,
        teach: bool,
        seconds: f64,
        c: &Counters,
        effectors: Vec<FinalEffector>,
    ) -> Self {
        let lateness_us = Percentiles::of(&c.lateness_ns);
        Statistics {
            robot: robot.to_string(),
            period_us,
            watchdog,
            teach,
            seconds,
            counts: c.counts,
            late_threshold_us: LATE_WAKEUP_US,
            worst_lateness_us: lateness_us.as_ref().map_or(0.0, |p| p.max),
            lateness_us,
            work_us: Percentiles::of(&c.work_ns),
            answer_us: Percentiles::of(&c.answer_ns),
            effectors,
            plant: serde_json::Map::new(),
        }
    }
}
