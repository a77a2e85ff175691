use super::*;
use crate::plant::{PointMass, PointMasses};

/// [`integrate`] with `masses` as the loop's plant (1 kg each, the default `--mass`).
fn integrate_masses(
    masses: &mut [PointMass],
    commanded: &[Option<Command>],
    skipped: u64,
    pulses: &mut ActivePushes,
    settings: &Settings,
) -> Clamped {
    let mut plant = PointMasses::at_rest(&[[0.0; 3]; MAX_EFFECTORS], settings.mass);
    plant.masses[..masses.len()].copy_from_slice(masses);
    let wrists = [[0.0, 0.0, 0.0, 1.0]; MAX_EFFECTORS];
    let n = commanded.len();
    let clamped = integrate(
        &mut plant,
        commanded,
        skipped,
        pulses,
        &wrists[..n],
        settings,
    );
    masses.copy_from_slice(&plant.masses[..masses.len()]);
    clamped
}

fn answer(state_seq: u64, stamp: u64) -> Command {
    Command {
        seq: state_seq,
        state_seq,
        state_timestamp_ns: stamp,
        sent_ns: stamp + 50_000,
        effector_count: 1,
        flags: COMMAND_ACTIVE,
        ..Default::default()
    }
}

#[test]
fn a_command_stays_fresh_for_the_watchdogs_periods() {
    let mut w = Watchdog::new(3, 1_000);
    assert!(w.fresh(0).is_none());
    // The answer to state 9 arrives before state 10 is published.
    w.offer(answer(9, 5_000), 10, 0, 1).unwrap();
    for next in 10..=12 {
        assert_eq!(w.fresh(next).map(|c| c.state_seq), Some(9), "{next}");
    }
    // States 10, 11 and 12 went unanswered: hold from state 13 on.
    assert!(w.fresh(13).is_none());
    // A late answer to an older state does not replace a newer one.
    w.offer(answer(8, 4_000), 13, 0, 1).unwrap();
    assert!(w.fresh(13).is_none());
    w.offer(answer(12, 8_000), 13, 0, 1).unwrap();
    assert_eq!(w.fresh(13).map(|c| c.state_seq), Some(12));
}

#[test]
fn commands_this_run_could_not_have_caused_are_refused() {
    let mut w = Watchdog::new(3, 1_000);
    // A state not published yet.
    assert_eq!(
        w.offer(answer(10, 5_000), 10, 0, 1),
        Err(Refused::FutureState)
    );
    // A state of an earlier run (stamped before this one started).
    assert_eq!(w.offer(answer(2, 500), 10, 0, 1), Err(Refused::EarlierRun));
    let mut two = answer(9, 5_000);
    two.effector_count = 2;
    assert_eq!(w.offer(two, 10, 0, 1), Err(Refused::EffectorCount));
    let mut nan = answer(9, 5_000);
    nan.effectors[0].acceleration[1] = f64::NAN;
    assert_eq!(w.offer(nan, 10, 0, 1), Err(Refused::NotFinite));
    let mut none = answer(9, 5_000);
    none.effector_count = 0;
    assert_eq!(w.offer(none, 10, 0, 1), Err(Refused::EffectorCount));
    // Effector 1's board, a state of one effector: no effector 1 to drive.
    assert_eq!(
        w.offer(answer(9, 5_000), 10, 1, 2),
        Err(Refused::EffectorCount)
    );
    assert!(w.fresh(10).is_none());
    // A NaN after a good command: the good one is dropped too, the effector holds at once.
    w.offer(answer(8, 5_000), 10, 0, 1).unwrap();
    assert!(w.fresh(10).is_some());
    assert_eq!(w.offer(nan, 10, 0, 1), Err(Refused::NotFinite));
    assert!(w.fresh(10).is_none());
    // On effector 0's board only effector 0's entry is read: a NaN in effector 1's is not.
    let mut two = answer(9, 5_000);
    two.effector_count = 2;
    two.effectors[1].acceleration[0] = f64::NAN;
    assert_eq!(w.offer(two, 10, 0, 2), Ok(()));
    // On effector 1's board, the same command is refused for it.
    let mut w1 = Watchdog::new(3, 1_000);
    assert_eq!(w1.offer(two, 10, 1, 2), Err(Refused::NotFinite));
    // Another shared-memory layout's command.
    let mut other = answer(9, 5_000);
    other.layout = skillspring_proto::shm::Layout(1);
    assert_eq!(w1.offer(other, 10, 0, 1), Err(Refused::Layout));
    // A NaN angular acceleration is refused when the command turns the wrist, and not read
    // when it does not.
    let mut spun = answer(9, 5_000);
    spun.effectors[0].angular_acceleration[2] = f64::NAN;
    assert_eq!(w1.offer(spun, 10, 0, 1), Ok(()));
    spun.flags |= COMMAND_ORIENTATION;
    assert_eq!(w1.offer(spun, 10, 0, 1), Err(Refused::NotFinite));
}

fn settings(extra: &[&str]) -> Settings {
    use clap::Parser;
    let mut argv = vec!["skillspring-joint-sim"];
    argv.extend_from_slice(extra);
    Settings::from_args(crate::config::Args::try_parse_from(argv).unwrap()).unwrap()
}

fn pushing(a: [f64; 3], effectors: u32) -> Command {
    let mut c = answer(9, 5_000);
    c.effector_count = effectors;
    for e in &mut c.effectors {
        e.acceleration = a;
    }
    c
}

#[test]
fn a_command_beyond_the_limits_is_clamped_counted_and_flagged_until_it_is_within() {
    let s = settings(&[]);
    let mut plant = [PointMass::default()];
    let mut pulses = ActivePushes::default();
    let mut counts = Counts::default();
    // An attractor jump: 500 m/s^2 asked, 20 applied, for 50 periods.
    let jump = pushing([500.0, 0.0, 0.0], 1);
    for _ in 0..50 {
        let clamped = integrate_masses(&mut plant, &[Some(jump)], 0, &mut pulses, &s);
        counts.record_limits(clamped);
        assert_eq!(state_flags(&[false], clamped), STATE_LIMITED);
    }
    assert!(
        (plant[0].velocity[0] - 50.0 * 20.0 * 1e-3).abs() < 1e-9,
        "{plant:?}"
    );
    assert_eq!(counts.limited_periods, 50);
    assert_eq!(counts.limited_acceleration, 50);
    assert_eq!(counts.limited_velocity, 0);
    // Within the limits again: applied as it is, the flag cleared, nothing counted.
    let gentle = pushing([1.0, 0.0, 0.0], 1);
    let clamped = integrate_masses(&mut plant, &[Some(gentle)], 0, &mut pulses, &s);
    counts.record_limits(clamped);
    assert_eq!(state_flags(&[false], clamped), 0);
    assert_eq!(state_flags(&[true], clamped), STATE_HOLDING | state_held(0));
    assert_eq!(
        state_flags(&[false, true], clamped),
        STATE_HOLDING | state_held(1)
    );
    assert_eq!(counts.limited_periods, 50);
    assert!(
        (plant[0].velocity[0] - (1.0 + 1e-3)).abs() < 1e-9,
        "{plant:?}"
    );
    // Held down to rest, no command: never flagged.
    let clamped = integrate_masses(&mut plant, &[None], 0, &mut pulses, &s);
    assert!(!clamped.any());
}

#[test]
fn after_a_late_wake_up_the_command_drives_one_period_and_the_skipped_ones_are_held() {
    let s = settings(&[]);
    let mut pulses = ActivePushes::default();
    let mut plant = [PointMass {
        position: [0.0; 3],
        velocity: [1.0, 0.0, 0.0],
    }];
    // 10 m/s^2 for one period, then 19 skipped periods held: v = (1 + 0.01) (1 - D dt)^19.
    let command = pushing([10.0, 0.0, 0.0], 1);
    integrate_masses(&mut plant, &[Some(command)], 19, &mut pulses, &s);
    let expected = 1.01 * (1.0 - 20.0 * 1e-3f64).powi(19);
    assert!((plant[0].velocity[0] - expected).abs() < 1e-12, "{plant:?}");
    // Integrating the command over all 20 periods would have reached 1.2 m/s.
    assert!(plant[0].velocity[0] < 1.0);
}

/// At the origin, moving at 0.5 m/s along x and -0.5 along z.
const MOVING: PointMass = PointMass {
    position: [0.0; 3],
    velocity: [0.5, 0.0, -0.5],
};

/// Effector `e` of `plant`, [`MOVING`] at first, was held for 300 periods: the watchdog's
/// deceleration, v0 (1 - D dt)^300 on each axis (the default D = 20/s, dt = 1 ms).
#[track_caller]
fn assert_held_300_periods_from_moving(plant: &[PointMass], e: usize) {
    let decay = (1.0 - 20.0 * 1e-3f64).powi(300);
    assert!(
        (plant[e].velocity[0] - 0.5 * decay).abs() < 1e-12,
        "{plant:?}"
    );
    assert!(
        (plant[e].velocity[2] + 0.5 * decay).abs() < 1e-12,
        "{plant:?}"
    );
}

#[test]
fn a_hold_command_decelerates_like_the_watchdog_and_sets_state_holding() {
    let s = settings(&[]);
    // A failed tick's answer, fresh, with ACTIVE left on and an acceleration in it: HOLD
    // wins over both. Its twin plant gets no command at all (the watchdog's hold).
    let mut hold = pushing([10.0, 0.0, 0.0], 1);
    hold.flags = COMMAND_ACTIVE | COMMAND_HOLD;
    let (mut asked, mut starved) = ([MOVING], [MOVING]);
    let (mut p1, mut p2) = (ActivePushes::default(), ActivePushes::default());
    let (mut asked_flags, mut starved_flags) = (Vec::new(), Vec::new());
    for _ in 0..300 {
        let (commanded, why) = decide(Some(&hold));
        let clamped = integrate_masses(&mut asked, &[commanded.copied()], 0, &mut p1, &s);
        asked_flags.push(state_flags(&[why.is_some()], clamped));
        let (commanded, why) = decide(None);
        let clamped = integrate_masses(&mut starved, &[commanded.copied()], 0, &mut p2, &s);
        starved_flags.push(state_flags(&[why.is_some()], clamped));
    }
    // The watchdog's deceleration, bit for bit.
    assert_eq!(asked, starved);
    assert_held_300_periods_from_moving(&asked, 0);
    // Every period published STATE_HOLDING, as under the watchdog.
    assert_eq!(asked_flags, vec![STATE_HOLDING | state_held(0); 300]);
    assert_eq!(starved_flags, asked_flags);
    // Told apart for the counters: only the watchdog's hold is a missed command.
    assert_eq!(decide(Some(&hold)), (None, Some(Hold::Commanded)));
    assert_eq!(decide(None), (None, Some(Hold::Watchdog)));
    // An ACTIVE command without HOLD drives; one with neither drives nothing, unflagged.
    let active = pushing([1.0, 0.0, 0.0], 1);
    assert_eq!(decide(Some(&active)), (Some(&active), None));
    let mut idle = hold;
    idle.flags = 0;
    assert_eq!(decide(Some(&idle)), (None, None));
}

#[test]
fn an_effector_without_a_command_of_its_own_is_held_to_rest() {
    let s = settings(&["--effectors", "2"]);
    let mut pulses = ActivePushes::default();
    let mut plant = [MOVING; 2];
    // Effector 0's board has a command, effector 1's none: effector 1 decelerates, not
    // drifts, even though effector 0's command has an entry for it.
    let command = pushing([1.0, 0.0, 0.0], 2);
    for _ in 0..300 {
        integrate_masses(&mut plant, &[Some(command), None], 0, &mut pulses, &s);
    }
    assert!((plant[0].velocity[0] - 0.8).abs() < 1e-9, "{plant:?}");
    assert_held_300_periods_from_moving(&plant, 1);
    // It coasted less than v0 / D = 2.5 cm.
    assert!(plant[1].position[0] < 0.025, "{plant:?}");
}
