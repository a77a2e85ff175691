//! Off the loop: logs hold transitions and error counts the loop only counts; once a second
//! sweeps dead iceoryx2 nodes (so that a killed peer's ports leave the services), repairs an
//! effector's command board a killed reproducer left claimed, and has the loop re-attach to a
//! replaced board; once a minute sums up the push queries refused, if there were new ones.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::guard::DropCounts;
use crate::ports;
use crate::stats::LoopStatus;

use crate::service::Shared;

/// Runs until `shared.stop`, looking every 50 ms.
pub fn run(
    shared: &Shared,
    iox_config: &iceoryx2::config::Config,
    robot: &str,
    effectors: usize,
    watchdog: u64,
) {
    let doctors = (0..effectors)
        .map(|e| match ports::BoardDoctor::new(iox_config, robot, e) {
            Ok(d) => Some(d),
            Err(err) => {
                tracing::warn!(
                    "{err}: a reproducer killed while holding effector {e}'s command board may not re-attach"
                );
                None
            }
        })
        .collect();
    let mut looks = Looks::default();
    let mut sweeper = Sweeper {
        doctors,
        // At start, as after a dead node was removed: its writer may have left a command
        // entry claimed.
        probe_board: true,
        reported_failure: false,
    };
    let mut last_sweep = Instant::now();
    // Refused queries are summed up once a minute when they grew (each reason also logs at
    // most once a second as it happens).
    let (mut reported_drops, mut last_drop_report) = (DropCounts::default(), Instant::now());
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
        if shared.status.running.load(Ordering::Acquire) {
            looks.report(&shared.status, watchdog);
        }
        if last_drop_report.elapsed() >= Duration::from_secs(60) {
            last_drop_report = Instant::now();
            let now = shared.drops.snapshot();
            if now != reported_drops {
                now.log("push queries refused so far");
                reported_drops = now;
            }
        }
        if last_sweep.elapsed() >= Duration::from_secs(1) {
            last_sweep = Instant::now();
            sweeper.sweep(shared, iox_config);
        }
    }
}

/// What the last look at the loop's status saw.
struct Looks {
    announced: bool,
    was_holding: bool,
    seen_entries: u64,
    errors: [u64; 3],
    reattaches: u64,
    fault_logged: bool,
}

impl Default for Looks {
    fn default() -> Self {
        // The loop starts holding, until the first command.
        Looks {
            announced: false,
            was_holding: true,
            seen_entries: 0,
            errors: [0; 3],
            reattaches: 0,
            fault_logged: false,
        }
    }
}

impl Looks {
    /// Logs what changed since the last look.
    fn report(&mut self, status: &LoopStatus, watchdog: u64) {
        if !self.announced {
            tracing::info!("holding until the first command");
            self.announced = true;
        }
        let holding = status.holding.load(Ordering::Relaxed);
        let entries = LoopStatus::load(&status.hold_entries);
        // Counting entries also reports holds shorter than the 50 ms between two looks.
        if entries > self.seen_entries {
            tracing::warn!(
                "holding: no fresh command for {watchdog} periods ({entries} hold(s) so far)"
            );
        }
        if !holding && (self.was_holding || entries > self.seen_entries) {
            tracing::info!("resumed");
        }
        self.was_holding = holding;
        self.seen_entries = entries;
        let now = [
            LoopStatus::load(&status.rejected_commands),
            LoopStatus::load(&status.publish_errors),
            LoopStatus::load(&status.notify_errors),
        ];
        let what = [
            "commands refused (wrong effector count, non-finite acceleration, or answering a state not published yet)",
            "state publications failed",
            "state-ready notifications failed",
        ];
        for i in 0..3 {
            if now[i] > self.errors[i] {
                tracing::warn!(total = now[i], "{} {}", now[i] - self.errors[i], what[i]);
            }
        }
        self.errors = now;
        let reattaches = LoopStatus::load(&status.command_reattaches);
        if reattaches > self.reattaches {
            tracing::info!("the command reader re-attached to the current command blackboard");
        }
        self.reattaches = reattaches;
        if let (false, Some(reason)) = (self.fault_logged, status.plant_fault.get()) {
            tracing::error!(
                "the plant faulted, every effector holds until the process restarts: {reason}"
            );
            self.fault_logged = true;
        }
    }
}

/// The once-a-second care of iceoryx2 resources and of the command boards.
struct Sweeper {
    /// One per effector's board.
    doctors: Vec<Option<ports::BoardDoctor>>,
    /// Set when a dead node was removed: its writer may have left a command entry claimed.
    probe_board: bool,
    reported_failure: bool,
}

impl Sweeper {
    fn sweep(&mut self, shared: &Shared, iox_config: &iceoryx2::config::Config) {
        let cleanup = ports::cleanup_dead_nodes(iox_config);
        if cleanup.removed > 0 {
            tracing::info!(
                removed = cleanup.removed,
                "removed the resources of dead iceoryx2 nodes (a peer died)"
            );
            self.probe_board = true;
        }
        let mut repaired = true;
        for (e, doctor) in self.doctors.iter().enumerate() {
            let Some(doctor) = doctor else { continue };
            if self.probe_board {
                repaired &= repair(doctor);
            }
            // Only a held effector's board: a replaced board gives no fresh commands, and the
            // loop re-attaches only while that effector holds.
            let held = shared.status.held[e].load(Ordering::Relaxed);
            if let Some(loop_node) = shared.loop_node.get().filter(|_| held) {
                if doctor.check(loop_node) != ports::BoardCheck::Attached {
                    shared.reattach[e].store(true, Ordering::Relaxed);
                }
            }
        }
        self.probe_board &= !repaired;
        // Once per failing streak, not every second.
        match (&cleanup.first_failure, self.reported_failure) {
            (Some(reason), false) => {
                tracing::warn!(failed = cleanup.failed, %reason, "cannot remove what dead iceoryx2 nodes left (will retry)");
                self.reported_failure = true;
            }
            (None, true) => self.reported_failure = false,
            _ => {}
        }
    }
}

/// Releases a claim a killed reproducer left on the command board; true when the board needs
/// no further look.
fn repair(doctor: &ports::BoardDoctor) -> bool {
    match doctor.repair_stale_claim() {
        Ok(ports::Repair::Released(released)) => {
            tracing::info!(released, "released the command entries killed reproducers still claimed (a restarted one takes slot 0 again)");
            true
        }
        Ok(ports::Repair::Replaced(reason)) => {
            tracing::warn!(%reason, "removed the command blackboard: a killed reproducer still claimed its entry and the claim cannot be released (the loop re-attaches to a new one; a reproducer retrying its attach gets it)");
            true
        }
        Ok(ports::Repair::Healthy) => true,
        // Again at the next sweep: a writer retrying its attach takes the port for a moment,
        // and a dead claim can only be released once no live writer is attached.
        Ok(ports::Repair::WriterAttached | ports::Repair::Busy) => false,
        Err(e) => {
            tracing::warn!("{e}");
            false
        }
    }
}
