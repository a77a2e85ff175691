//! The wrists' rotational point masses, through the process: a command carrying an orientation
//! (`COMMAND_ORIENTATION`) turns its wrist to the attractor within the rotational limits,
//! overriding the `--wrist` script; a command without one leaves the script in charge. The
//! test answers every state as a reproducer would, with the orientation spring of
//! docs/method.md item 12 computed from the state's orientation and angular velocity.

mod support;

use std::time::{Duration, Instant};

use skillspring_proto::quat::angular_error;
use skillspring_proto::shm::{
    EffectorCommand, RobotState, COMMAND_ACTIVE, COMMAND_ORIENTATION, STATE_LIMITED,
};
use skillspring_test_support::Process;
use support::{assert_no_failures, joint_sim, per_test, stats_at_exit, Peer};

const WAIT: Duration = Duration::from_secs(10);

fn about(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let s = (angle / 2.0).sin();
    [axis[0] * s, axis[1] * s, axis[2] * s, (angle / 2.0).cos()]
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// joint-sim (watchdog 100 periods, `extra` flags) with a `--wrist` script turning effector 0
/// a quarter turn about z by t = 0.4 s (and holding it there), and the test as its reproducer,
/// once the first state is out; the quarter turn.
fn started(test: &str, extra: &[&str]) -> (Peer, Process, [f64; 4]) {
    let (prefix, robot, dir) = per_test(test);
    let quarter = about([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2);
    let script = dir.join("wrist.json");
    let key = format!(r#"{{"t": 0.4, "effector": 0, "orientation": {quarter:?}}}"#);
    std::fs::write(&script, format!("[{key}]")).unwrap();
    let peer = Peer::reproducer(&prefix, &robot, true, WAIT);
    let mut flags = vec!["--watchdog", "100", "--wrist", script.to_str().unwrap()];
    flags.extend_from_slice(extra);
    let sim = joint_sim(&prefix, &robot, dir.join("sim.log"), &flags);
    peer.wait_for(WAIT, |_| true).expect("a first state");
    (peer, sim, quarter)
}

/// The orientation spring to `target` at the state's wrist, `kp` and `kv` on the diagonal.
fn spring(state: &RobotState, target: [f64; 4], kp: f64, kv: f64) -> (EffectorCommand, u32) {
    let hand = &state.effectors[0];
    let e = angular_error(target, hand.orientation);
    let w = hand.angular_velocity;
    let mut c = EffectorCommand {
        angular_acceleration: [0, 1, 2].map(|r| kp * e[r] - kv * w[r]),
        orientation_attractor: target,
        ..Default::default()
    };
    for r in 0..3 {
        c.orientation_stiffness[r * 4] = kp;
        c.orientation_damping[r * 4] = kv;
    }
    (c, COMMAND_ACTIVE | COMMAND_ORIENTATION)
}

#[test]
fn a_command_without_orientation_leaves_the_wrist_to_its_script() {
    let (peer, mut sim, quarter) = started("spinscript", &[]);
    let started = Instant::now();
    let seen = peer.reproduce_with(Duration::from_millis(800), |_| {
        (EffectorCommand::default(), COMMAND_ACTIVE)
    });
    println!("{} states in {:?}", seen.len(), started.elapsed());
    // While the script turns (0 to 0.4 s: pi/2 in 0.4 s about z), the state says so.
    let turning: Vec<&RobotState> = seen.iter().filter(|s| (50..350).contains(&s.seq)).collect();
    assert!(
        turning.len() > 100,
        "{} states while turning",
        turning.len()
    );
    // Each state but those after a late wake-up (whose skipped periods are held, the
    // script's turn all in the first of them) at the script's speed.
    let at_speed = |s: &&&RobotState| {
        let w = s.effectors[0].angular_velocity;
        (w[2] - std::f64::consts::PI * 1.25).abs() < 0.05 && w[0].abs() < 1e-6
    };
    let matching = turning.iter().filter(at_speed).count();
    assert!(
        matching * 10 >= turning.len() * 9,
        "{matching} of {} states at the script's speed, e.g. {:?}",
        turning.len(),
        turning.iter().find(|s| !at_speed(s))
    );
    // Then the quarter turn, held at rest.
    let last = seen.last().expect("states");
    assert!(last.seq > 500, "{last:?}");
    let hand = &last.effectors[0];
    assert!(
        norm(angular_error(quarter, hand.orientation)) < 1e-9,
        "{hand:?}"
    );
    assert_eq!(hand.angular_velocity, [0.0; 3]);
    let stats = stats_at_exit(&mut sim, WAIT);
    assert_no_failures(&stats);
    assert_eq!(stats["limited_angular_acceleration"], 0, "{stats}");
}

#[test]
fn a_command_with_orientation_turns_the_wrist_to_its_attractor_within_the_limits() {
    // The script would turn the wrist from the first command on; the skill does.
    let flags = ["--wrist-clock", "drive", "--max-angular-velocity", "1.5"];
    let (peer, mut sim, quarter) = started("spinturn", &flags);
    // 120 degrees about a skew axis, stiff enough that the limits clamp the start.
    let target = about([0.6, 0.0, 0.8], 2.0 * std::f64::consts::PI / 3.0);
    let seen = peer.reproduce_with(Duration::from_millis(3000), |s| {
        spring(s, target, 100.0, 20.0)
    });
    let last = seen.last().expect("states");
    let hand = &last.effectors[0];
    let left = norm(angular_error(target, hand.orientation)).to_degrees();
    println!(
        "{} states; {left:.4} degrees from the attractor",
        seen.len()
    );
    assert!(left < 1.0, "{left} degrees from the attractor: {hand:?}");
    // The skill turned it, not the script (the quarter turn about z is far from the target).
    assert!(norm(angular_error(quarter, hand.orientation)) > 1.0);
    let fastest = seen
        .iter()
        .map(|s| norm(s.effectors[0].angular_velocity))
        .fold(0.0, f64::max);
    assert!(fastest <= 1.5 + 1e-9, "{fastest} rad/s");
    assert!(fastest > 1.4, "the limit never reached: {fastest} rad/s");
    let limited = seen.iter().filter(|s| s.flags & STATE_LIMITED != 0).count();
    assert!(limited > 50, "{limited} states limited");
    let stats = stats_at_exit(&mut sim, WAIT);
    assert_no_failures(&stats);
    assert!(
        stats["limited_angular_velocity"].as_u64() > Some(50),
        "{stats}"
    );
    assert!(
        stats["limited_angular_acceleration"].as_u64() > Some(10),
        "{stats}"
    );
    assert!(
        stats["limited_periods"].as_u64() >= Some(limited as u64),
        "{stats}"
    );
}

#[test]
fn a_non_finite_angular_acceleration_is_refused_and_holds() {
    let (peer, mut sim, _) = started("spinnan", &[]);
    let seen = peer.reproduce_with(Duration::from_millis(300), |_| {
        let c = EffectorCommand {
            angular_acceleration: [f64::NAN, 0.0, 0.0],
            ..Default::default()
        };
        (c, COMMAND_ACTIVE | COMMAND_ORIENTATION)
    });
    let last = seen.last().expect("states");
    assert!(last.effectors[0]
        .angular_velocity
        .iter()
        .all(|w| w.is_finite()));
    assert!(
        last.flags & skillspring_proto::shm::STATE_HOLDING != 0,
        "{last:?}"
    );
    let stats = stats_at_exit(&mut sim, WAIT);
    assert!(stats["rejected_commands"].as_u64() > Some(50), "{stats}");
}
