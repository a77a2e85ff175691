//! The control loop: one thread, absolute deadlines `t_k = t_0 + k * period`, and per period a
//! fixed sequence. Budget: about 5 us of work per period (p99 about 10 us on the 2-core dev
//! machine; `work_us` in the statistics). No lock, log or await, and no allocation of its own:
//! the one allocation per period is iceoryx2 0.10's bookkeeping object for the loaned state
//! sample (`tests/loop_alloc.rs` pins that count). The sequence:
//!
//! 1. wake at the deadline (record the lateness; a whole period late or more skips the missed
//!    deadlines, which are still integrated, so simulated time keeps to the wall clock, but
//!    held: see step 5);
//! 2. read each effector's command blackboard (a copy of its newest command; a new one is
//!    checked once); after a reproducer crash, re-attach to a replaced board (while that
//!    effector holds only);
//! 3. decide each effector's drive (`decide`): a command is *fresh* while it answers one of the
//!    last `watchdog` states published (the first fresh one marks its effector attached: the
//!    periods missed from then on are also counted as `missed_after_attach`); a fresh ACTIVE
//!    command on effector n's board drives effector n, clamped to the limits (`limits.rs`;
//!    counted, `STATE_LIMITED`), anything else holds it (decelerate to rest); no fresh command
//!    at all is a watchdog hold, and a fresh `COMMAND_HOLD` command is the same hold, asked
//!    for (`STATE_HOLDING` and the effector's `state_held` bit); in teach mode (`--teach`) all
//!    of this is decided and counted as usual, then the commands are dropped
//!    (`ignored_commands`): every effector rests under the teach damping and is held;
//! 4. start the pushes that are due (zenoh queue, script);
//! 5. integrate the plant over the period, the command for one period only (`integrate`);
//! 6. publish the state (sequence = states published so far) and notify `state-ready`; write
//!    the same positions and measurement time to the pose snapshot (`pose.rs`: atomic stores,
//!    read by the zenoh pose publisher, never waited on).
//!
//! So the state published at deadline k is the plant after the period driven by the command
//! answering state k-1: the one-step closed loop a reproducer integrating eq. 1 expects. Two
//! arms are two reproducers answering the same states, each on its effector's board.

use std::sync::atomic::{AtomicBool, Ordering};

use skillspring_proto::shm::{
    monotonic_ns, state_held, Command, EffectorState, RobotState, COMMAND_ACTIVE, COMMAND_HOLD,
    COMMAND_ORIENTATION, MAX_EFFECTORS, SHM_LAYOUT, STATE_HOLDING, STATE_LIMITED,
};

use crate::clock::wait_until;
use crate::config::Settings;
use crate::limits::Clamped;
use crate::plant::{Drive, PeriodInput, Plant};
use crate::ports::RobotPorts;
use crate::pose::{Measurement, PoseSnapshot};
use crate::push::{ActivePushes, PushQueue, ScriptedPush};
use crate::spin::Turn;
use crate::stats::{Counters, Counts, FinalEffector, LoopStatus, Statistics, LATE_WAKEUP_US};
use crate::wrist::WristClock;

/// What the loop reads from other threads.
pub struct Inputs<'a> {
    /// Set by the signal handler (or `--seconds`); checked once per period.
    pub stop: &'a AtomicBool,
    pub pushes: &'a PushQueue,
    pub status: &'a LoopStatus,
    /// Set by the monitor when an effector's command board this loop reads was replaced.
    pub reattach: &'a [AtomicBool; MAX_EFFECTORS],
    /// Written every period with the state's positions, for the pose publisher.
    pub poses: &'a PoseSnapshot,
}

/// The watchdog's view of the newest command on one effector's board.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    periods: u64,
    /// Commands answering states stamped before this are from another run of the joint side.
    run_start_ns: u64,
    newest: Option<Command>,
}

/// Why a command was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Its `layout` is not [`SHM_LAYOUT`].
    Layout,
    EffectorCount,
    NotFinite,
    /// It answers a state not published yet.
    FutureState,
    /// It answers a state of an earlier run of the joint side (left on the blackboard).
    EarlierRun,
}

impl Watchdog {
    pub fn new(periods: u64, run_start_ns: u64) -> Self {
        Watchdog {
            periods,
            run_start_ns,
            newest: None,
        }
    }

    /// Takes a command received on effector `effector`'s board if it has this layout and
    /// answers a state of this run (`next_seq`: the sequence the next state will get) of a
    /// robot with `effectors` effectors (its count: above `effector`, at most `effectors`)
    /// with a finite acceleration for `effector`, and a finite angular one if it turns the
    /// wrist (the other entries are not read; a non-finite one also drops the command taken
    /// before, so the effector holds); the one with the newest state wins.
    pub fn offer(
        &mut self,
        command: Command,
        next_seq: u64,
        effector: usize,
        effectors: usize,
    ) -> Result<(), Refused> {
        if command.layout.0 != SHM_LAYOUT {
            return Err(Refused::Layout);
        }
        let count = command.effector_count as usize;
        if count <= effector || count > effectors {
            return Err(Refused::EffectorCount);
        }
        let ours = &command.effectors[effector];
        let turns = command.flags & COMMAND_ORIENTATION != 0;
        let finite = |v: &[f64]| v.iter().all(|a| a.is_finite());
        if !finite(&ours.acceleration) || (turns && !finite(&ours.angular_acceleration)) {
            // A reproducer that computes NaN is not followed a moment longer: the effector
            // holds from this period, not when the watchdog would notice the silence.
            self.newest = None;
            return Err(Refused::NotFinite);
        }
        if command.state_timestamp_ns < self.run_start_ns {
            return Err(Refused::EarlierRun);
        }
        if command.state_seq >= next_seq {
            return Err(Refused::FutureState);
        }
        if self.newest.is_none_or(|n| command.state_seq >= n.state_seq) {
            self.newest = Some(command);
        }
        Ok(())
    }

    /// The newest command if it answers one of the last `periods` states before `next_seq`.
    pub fn fresh(&self, next_seq: u64) -> Option<&Command> {
        self.newest
            .as_ref()
            .filter(|c| c.state_seq + self.periods >= next_seq)
    }
}

/// Runs the loop on `plant` until `inputs.stop` is set and returns its statistics.
pub fn run<P: Plant>(
    settings: &Settings,
    plant: &mut P,
    ports: &mut RobotPorts,
    inputs: Inputs<'_>,
) -> Statistics {
    let period_ns = settings.period.as_nanos() as u64;
    let dt = settings.period.as_secs_f64();
    let t0 = monotonic_ns() + period_ns;
    let mut l = Period::new(settings, t0);
    let mut slot: u64 = 0;
    let mut woke = t0;
    inputs.status.holding.store(true, Ordering::Relaxed);
    inputs.status.running.store(true, Ordering::Release);

    while !inputs.stop.load(Ordering::Relaxed) {
        // 1. Wake.
        let deadline = t0 + slot * period_ns;
        woke = wait_until(deadline, settings.spin);
        let skipped = l.woke(woke.saturating_sub(deadline), period_ns);
        slot += skipped;
        let grid_s = (slot * period_ns) as f64 * 1e-9;

        // 2. The newest commands; 3. the drive.
        l.read_commands(ports, inputs.reattach);
        let commanded = l.drive(plant, inputs.status);
        l.mark_driven(&commanded, grid_s);
        l.turn_wrists(grid_s);

        // 4. Pushes due now.
        l.start_pushes(inputs.pushes, grid_s, dt);

        // 5. Integrate (the skipped periods held).
        let clamped = integrate(
            plant,
            &commanded[..settings.effectors],
            skipped,
            &mut l.pulses,
            &l.wrists[..settings.effectors],
            settings,
        );
        l.counters.counts.record_limits(clamped);

        // 6. Publish and wake the reproducer; the poses' snapshot.
        l.publish(plant, ports, clamped, woke, inputs.poses);
        slot += 1;
        publish_status(inputs.status, &l.counters.counts, l.starved, &l.held);
    }

    inputs.status.running.store(false, Ordering::Release);
    l.statistics(plant, period_ns, woke.saturating_sub(t0))
}

/// What the loop keeps from one period to the next.
struct Period<'a> {
    settings: &'a Settings,
    counters: Counters,
    pulses: ActivePushes,
    next_scripted: usize,
    /// Each effector is held (at rest) until its first command.
    held: [bool; MAX_EFFECTORS],
    /// Held by the watchdog (no fresh command on an effector in use, see `drive`), the part
    /// of the holds the counters are about.
    starved: bool,
    /// A fresh command was seen on the effector's board (`Counts::missed_after_attach`).
    attached: [bool; MAX_EFFECTORS],
    /// The sequence the next published state gets.
    seq: u64,
    watchdog: [Watchdog; MAX_EFFECTORS],
    /// (seq, sent_ns) of the last command read on each board, so that each is checked once.
    last_command: [(u64, u64); MAX_EFFECTORS],
    /// Each wrist's place in its keyframes (`Wrists::at`).
    wrist_cursor: [usize; MAX_EFFECTORS],
    /// When (`grid_s`) a command first drove each effector (`WristClock::Drive`).
    driven_since: [Option<f64>; MAX_EFFECTORS],
    /// Each wrist's orientation this period (the script's, `turn_wrists`): the plant's target,
    /// and the state's orientation for a plant that measures none.
    wrists: [[f64; 4]; MAX_EFFECTORS],
}

impl<'a> Period<'a> {
    fn new(settings: &'a Settings, t0: u64) -> Self {
        Period {
            settings,
            counters: Counters::new(),
            pulses: ActivePushes::default(),
            next_scripted: 0,
            held: [true; MAX_EFFECTORS],
            starved: true,
            attached: [false; MAX_EFFECTORS],
            seq: 0,
            watchdog: [Watchdog::new(settings.watchdog, t0); MAX_EFFECTORS],
            last_command: [(0, 0); MAX_EFFECTORS],
            wrist_cursor: [0; MAX_EFFECTORS],
            driven_since: [None; MAX_EFFECTORS],
            wrists: [[0.0, 0.0, 0.0, 1.0]; MAX_EFFECTORS],
        }
    }

    /// Step 1: records the wake-up's lateness; returns the whole periods it skipped.
    fn woke(&mut self, late_ns: u64, period_ns: u64) -> u64 {
        self.counters.lateness_ns.saturating_record(late_ns);
        if late_ns > LATE_WAKEUP_US * 1000 {
            self.counters.counts.late_wakeups += 1;
        }
        let skipped = late_ns / period_ns;
        self.counters.counts.skipped_periods += skipped;
        skipped
    }

    /// Step 2: each effector's newest command, checked once when it changes. Re-attaching to
    /// a replaced command board (after a reproducer crashed) is the one step here that does
    /// file-system work and allocates: it happens only while that effector holds, on the
    /// monitor's word.
    fn read_commands(&mut self, ports: &mut RobotPorts, reattach: &[AtomicBool; MAX_EFFECTORS]) {
        for (e, reattach) in reattach.iter().enumerate().take(self.settings.effectors) {
            let c = &mut self.counters;
            if self.held[e] && reattach.swap(false, Ordering::Relaxed) {
                match ports.reattach_commands(e) {
                    Ok(()) => c.counts.command_reattaches += 1,
                    Err(_) => c.counts.reattach_errors += 1,
                }
            }
            self.read_command(ports.command(e), e);
        }
    }

    fn read_command(&mut self, command: Command, e: usize) {
        let c = &mut self.counters;
        // `sent_ns` 0 is `Command::default()`, what a fresh board holds: not a command.
        if command.sent_ns == 0 || (command.seq, command.sent_ns) == self.last_command[e] {
            return;
        }
        self.last_command[e] = (command.seq, command.sent_ns);
        c.counts.commands_received += 1;
        match self.watchdog[e].offer(command, self.seq, e, self.settings.effectors) {
            Ok(()) => c
                .answer_ns
                .saturating_record(command.sent_ns.saturating_sub(command.state_timestamp_ns)),
            // A previous run's last answer, not a fault of the reproducer.
            Err(Refused::EarlierRun) => {}
            Err(_) => c.counts.rejected_commands += 1,
        }
    }

    /// Step 3: the command that drives each effector this period (copies: the plant is
    /// integrated next). The counters are the robot's: a period is a missed command when an
    /// effector in use has no fresh one, in use being an effector whose board has had one (and
    /// before any has, effector 0: the start-up periods), so that an arm nobody drives on a
    /// two-armed robot is held without counting as a reproducer's miss.
    /// A faulted plant (`Plant::fault`) holds every effector, told to the monitor once.
    fn drive(
        &mut self,
        plant: &impl Plant,
        status: &LoopStatus,
    ) -> [Option<Command>; MAX_EFFECTORS] {
        let mut commanded = [None; MAX_EFFECTORS];
        let mut starved = false;
        for (e, out) in commanded
            .iter_mut()
            .enumerate()
            .take(self.settings.effectors)
        {
            let fresh = self.watchdog[e].fresh(self.seq);
            self.attached[e] |= fresh.is_some();
            let (command, hold) = decide(fresh);
            starved |= hold == Some(Hold::Watchdog) && self.attached[e];
            self.held[e] = hold.is_some();
            *out = command.copied();
        }
        // Before the first fresh command on any board: the start-up periods, missed.
        let any_attached = self.attached.iter().any(|&a| a);
        starved |= !any_attached;
        let c = &mut self.counters.counts;
        // From the first fresh command on, a reproducer is attached: the periods missed from
        // then on are counted apart from the start-up ones.
        c.periods_after_attach += any_attached as u64;
        if starved {
            c.missed_commands += 1;
            c.missed_after_attach += any_attached as u64;
            if !self.starved {
                c.hold_entries += 1;
            }
        }
        self.starved = starved;
        if let Some(reason) = plant.fault() {
            for (held, command) in self.held.iter_mut().zip(&mut commanded) {
                *command = None;
                *held = true;
            }
            // Set once (no allocation: a static string); the monitor logs it.
            let _ = status.plant_fault.set(reason);
            return commanded;
        }
        // Teach mode: zero stiffness. The commands were judged as usual (the watchdog and its
        // counters), but nothing drives the effectors: they rest, and only pushes move them.
        if self.settings.teach_damping.is_some() {
            for (held, command) in self.held.iter_mut().zip(&mut commanded) {
                c.ignored_commands += command.take().is_some() as u64;
                *held = true;
            }
        }
        commanded
    }

    /// Step 3, for the wrists: the first period each effector is driven.
    fn mark_driven(&mut self, commanded: &[Option<Command>; MAX_EFFECTORS], grid_s: f64) {
        for (since, command) in self.driven_since.iter_mut().zip(commanded) {
            if since.is_none() && command.is_some() {
                *since = Some(grid_s);
            }
        }
    }

    /// Effector `e`'s wrist time at `grid_s` on the wrists' clock.
    fn wrist_time(&self, e: usize, grid_s: f64) -> f64 {
        match self.settings.wrists.clock {
            WristClock::Start => grid_s,
            WristClock::Drive => self.driven_since[e].map_or(0.0, |t0| grid_s - t0),
        }
    }

    /// Step 3, for the wrists: each one's orientation at `grid_s` on its clock.
    fn turn_wrists(&mut self, grid_s: f64) {
        for e in 0..self.settings.effectors {
            let t = self.wrist_time(e, grid_s);
            self.wrists[e] = self.settings.wrists.at(e, t, &mut self.wrist_cursor[e]);
        }
    }

    /// Step 4: the pushes queued by zenoh, and the scripted ones due by `grid_s`.
    fn start_pushes(&mut self, queue: &PushQueue, grid_s: f64, dt: f64) {
        let script: &[ScriptedPush] = &self.settings.script;
        while let Some(push) = queue.take() {
            self.pulses.start(push, dt);
            self.counters.counts.pushes += 1;
        }
        while let Some(s) = script.get(self.next_scripted).filter(|s| s.t <= grid_s) {
            self.pulses.start(s.push, dt);
            self.counters.counts.pushes += 1;
            self.next_scripted += 1;
        }
    }

    /// Step 6: publishes the state (the plant as measured; a wrist the plant does not measure
    /// at its script's orientation), wakes the reproducer, and leaves the state's poses and
    /// time in the pose snapshot.
    fn publish(
        &mut self,
        plant: &impl Plant,
        ports: &mut RobotPorts,
        clamped: Clamped,
        woke: u64,
        poses: &PoseSnapshot,
    ) {
        let effectors = self.settings.effectors;
        let mut state = RobotState {
            seq: self.seq,
            timestamp_ns: monotonic_ns(),
            effector_count: effectors as u32,
            flags: state_flags(&self.held[..effectors], clamped),
            ..RobotState::default()
        };
        for (e, out) in state.effectors[..effectors].iter_mut().enumerate() {
            let m = plant.measured(e);
            *out = EffectorState {
                position: m.position,
                orientation: m.orientation.unwrap_or(self.wrists[e]),
                velocity: m.velocity,
                angular_velocity: m.angular_velocity,
            };
        }
        let c = &mut self.counters;
        let sent = match ports.state.loan_uninit() {
            Ok(sample) => sample.write_payload(state).send().is_ok(),
            Err(_) => false,
        };
        if !sent {
            c.counts.publish_errors += 1;
        }
        if ports.state_ready.notify().is_err() {
            c.counts.notify_errors += 1;
        }
        let mut measured = Measurement {
            state_seq: state.seq,
            measured_ns: state.timestamp_ns,
            positions: [[0.0; 3]; MAX_EFFECTORS],
            orientations: [[0.0; 4]; MAX_EFFECTORS],
        };
        for (k, e) in state.effectors.iter().enumerate() {
            (measured.positions[k], measured.orientations[k]) = (e.position, e.orientation);
        }
        poses.write(&measured);
        c.work_ns
            .saturating_record(monotonic_ns().saturating_sub(woke));
        self.seq += 1;
        c.counts.periods = self.seq;
        if self.held[..effectors].iter().any(|&h| h) {
            c.counts.held_periods += 1;
        }
    }

    /// The run's statistics (after the loop: this allocates).
    fn statistics(&self, plant: &impl Plant, period_ns: u64, ran_ns: u64) -> Statistics {
        let finals = (0..self.settings.effectors)
            .map(|e| {
                let m = plant.measured(e);
                FinalEffector {
                    position: m.position,
                    velocity: m.velocity,
                }
            })
            .collect();
        let mut stats = Statistics::new(
            &self.settings.robot,
            period_ns / 1000,
            self.settings.watchdog,
            self.settings.teach_damping.is_some(),
            ran_ns as f64 * 1e-9,
            &self.counters,
            finals,
        );
        stats.plant = plant.report();
        stats
    }
}

/// Why the robot is held this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    /// No fresh command: the reproducer is silent or too late.
    Watchdog,
    /// The fresh command says `COMMAND_HOLD` (the reproducer could not compute one).
    Commanded,
}

/// Step 3: the command that drives the plant this period, and why it is held if it is. A
/// `COMMAND_HOLD` command is held exactly as no command at all (decelerate to rest,
/// `STATE_HOLDING`), whatever its other bits and accelerations; a fresh command that is
/// neither ACTIVE nor HOLD (a reproducer without a model, or paused at the start) drives
/// nothing either, but is not reported as a hold.
pub fn decide(fresh: Option<&Command>) -> (Option<&Command>, Option<Hold>) {
    match fresh {
        None => (None, Some(Hold::Watchdog)),
        Some(c) if c.flags & COMMAND_HOLD != 0 => (None, Some(Hold::Commanded)),
        Some(c) if c.flags & COMMAND_ACTIVE != 0 => (Some(c), None),
        Some(_) => (None, None),
    }
}

/// Step 5: integrates `plant` over this period and the `skipped` ones before it, and says
/// which limits the commands took. `commanded[e]` (effector e's board) drives effector e for
/// one period only, the one after the state it answers (what it was computed for), clamped to
/// the limits, and its wrist too if it carries an orientation (`spin::Turn`); an effector
/// without one and every skipped period are held (decelerate to rest, `a = -D v`, D the hold
/// damping, or in teach mode, where no command comes this far, the teach damping:
/// `a = F / m - c v` for a hand moved by pushes alone; a wrist left free, `spin.rs`).
/// Why hold the skipped periods rather than integrate the command over them: the command is
/// eq. 1 evaluated at a state now several periods old, `K^P (y - x) - K^V dx` with a stale `x`
/// and `dx`; applied open loop over a stall (tens of ms on a busy host) it keeps accelerating
/// past where the feedback would have turned, while holding is what the joint side does
/// whenever it has no fresh command to follow (the watchdog), never reverses a velocity, and
/// the next fresh command resumes from the measured state. Pushes act in every period.
pub fn integrate<P: Plant>(
    plant: &mut P,
    commanded: &[Option<Command>],
    skipped: u64,
    pulses: &mut ActivePushes,
    wrists: &[[f64; 4]],
    settings: &Settings,
) -> Clamped {
    let effectors = commanded.len();
    let dt = settings.period.as_secs_f64();
    let damping = settings.rest_damping();
    let (hold, free) = (Drive::Hold { damping }, Turn::Free { damping });
    let mut clamped = Clamped::default();
    let (mut drives, mut turns) = ([hold; MAX_EFFECTORS], [free; MAX_EFFECTORS]);
    for (e, command) in commanded.iter().enumerate() {
        if let Some(c) = command {
            let (m, limits) = (plant.measured(e), &settings.limits);
            let (a, why) = limits.clamp(c.effectors[e].acceleration, m.position, m.velocity, dt);
            let (turn, turned) = Turn::of(c, e, m.angular_velocity, limits, damping, dt);
            clamped |= why;
            clamped |= turned;
            (drives[e], turns[e]) = (Drive::Commanded(a), turn);
        }
    }
    let forces = pulses.forces_this_period();
    clamped |= plant.step(PeriodInput {
        drives: &drives[..effectors],
        turns: &turns[..effectors],
        forces: &forces[..effectors],
        wrists,
        dt,
    });
    let (held, free) = ([hold; MAX_EFFECTORS], [free; MAX_EFFECTORS]);
    for _ in 0..skipped {
        let forces = pulses.forces_this_period();
        plant.step(PeriodInput {
            drives: &held[..effectors],
            turns: &free[..effectors],
            forces: &forces[..effectors],
            wrists,
            dt,
        });
    }
    clamped
}

/// The state's `STATE_*` bits after a period in which the effectors `held` were held.
pub fn state_flags(held: &[bool], clamped: Clamped) -> u32 {
    let mut flags = 0;
    for (e, _) in held.iter().enumerate().filter(|(_, &h)| h) {
        flags |= STATE_HOLDING | state_held(e);
    }
    if clamped.any() {
        flags |= STATE_LIMITED;
    }
    flags
}

/// Mirrors the counters the monitor thread reports on (relaxed stores: a few per period);
/// `holding` is the watchdog's hold, the one the monitor warns about.
fn publish_status(status: &LoopStatus, c: &Counts, holding: bool, held: &[bool; MAX_EFFECTORS]) {
    let relaxed = Ordering::Relaxed;
    status.holding.store(holding, relaxed);
    for (out, &h) in status.held.iter().zip(held) {
        out.store(h, relaxed);
    }
    status.hold_entries.store(c.hold_entries, relaxed);
    status.periods.store(c.periods, relaxed);
    status.rejected_commands.store(c.rejected_commands, relaxed);
    status.publish_errors.store(c.publish_errors, relaxed);
    status.notify_errors.store(c.notify_errors, relaxed);
    status
        .command_reattaches
        .store(c.command_reattaches, relaxed);
    status.reattach_errors.store(c.reattach_errors, relaxed);
}

#[cfg(test)]
mod tests;
