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
