use super::*;
use skillspring_proto::quat::{angular_error, IDENTITY};
use skillspring_proto::shm::{Command, COMMAND_ACTIVE};

const DT: f64 = 1e-3;

/// joint-sim's default limits (its flags').
fn limits() -> Limits {
    use clap::Parser;
    let args = crate::config::Args::try_parse_from(["skillspring-joint-sim"]).unwrap();
    crate::config::Settings::from_args(args).unwrap().limits
}

fn about(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let s = (angle / 2.0).sin();
    [axis[0] * s, axis[1] * s, axis[2] * s, (angle / 2.0).cos()]
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// A command on effector 0 with the orientation spring `kp 2 Log(target q^-1) - kv w` at
/// the wrist's measured `q` and `w` (what a reproducer sends).
fn spring(target: [f64; 4], q: [f64; 4], w: [f64; 3], kp: f64, kv: f64) -> Command {
    let mut c = Command {
        effector_count: 1,
        flags: COMMAND_ACTIVE | COMMAND_ORIENTATION,
        ..Command::default()
    };
    let e = angular_error(target, q);
    let out = &mut c.effectors[0];
    out.angular_acceleration = [0, 1, 2].map(|r| kp * e[r] - kv * w[r]);
    out.orientation_attractor = target;
    for r in 0..3 {
        out.orientation_stiffness[r * 4] = kp;
        out.orientation_damping[r * 4] = kv;
    }
    c
}

#[test]
fn a_constant_angular_acceleration_turns_the_wrist_as_a_rigid_body_does() {
    // 1 rad/s^2 about z for 1 s from rest: w = 1 rad/s, and the angle is
    // dt^2 n (n + 1) / 2 = 0.5005 rad (semi-implicit Euler, as the position's).
    let mut spin = Spin::default();
    for _ in 0..1000 {
        spin.step(Turn::Commanded([0.0, 0.0, 1.0]), IDENTITY, DT);
    }
    assert!((spin.angular_velocity[2] - 1.0).abs() < 1e-9, "{spin:?}");
    let q = spin.orientation.unwrap();
    let turned = about([0.0, 0.0, 1.0], 0.5005);
    assert!(norm(angular_error(turned, q)) < 1e-9, "{q:?}");
    assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12);
}

#[test]
fn the_orientation_spring_turns_the_wrist_to_its_attractor_within_the_limits() {
    // From the identity to 120 degrees about a skew axis, with stiff gains that the limits
    // clamp at first.
    let axis = [0.6, 0.0, 0.8];
    let target = about(axis, 2.0 * std::f64::consts::PI / 3.0);
    let (kp, kv) = (400.0, 40.0);
    let mut spin = Spin::default();
    spin.step(Turn::Free { damping: 20.0 }, IDENTITY, DT);
    let (mut clamped, mut worst_w) = (0, 0.0f64);
    for _ in 0..4000 {
        let q = spin.orientation.unwrap();
        let command = spring(target, q, spin.angular_velocity, kp, kv);
        let (turn, why) = Turn::of(&command, 0, spin.angular_velocity, &limits(), 20.0, DT);
        let Turn::Commanded(a) = turn else {
            panic!("an orientation command is a commanded turn: {turn:?}");
        };
        assert!(norm(a) <= 25.0 + 1e-9, "{a:?}");
        clamped += why.any() as u32;
        spin.step(turn, IDENTITY, DT);
        worst_w = worst_w.max(norm(spin.angular_velocity));
    }
    assert!(worst_w <= 2.5 + 1e-9, "{worst_w} rad/s");
    assert!(clamped > 100, "the limits clamped {clamped} periods");
    let left = norm(angular_error(target, spin.orientation.unwrap()));
    assert!(left < 1e-3, "{left} rad from the attractor");
    // The script's orientation (the identity all along) played no part.
    assert!(spin.commanded);
}

#[test]
fn without_an_orientation_command_the_script_turns_the_wrist_at_its_own_speed() {
    let mut spin = Spin::default();
    let free = Turn::Free { damping: 20.0 };
    // The script turns at 0.5 rad/s about x.
    for k in 0..200 {
        let script = about([1.0, 0.0, 0.0], 0.5 * k as f64 * DT);
        spin.step(free, script, DT);
        assert_eq!(spin.orientation, Some(script));
    }
    assert!((spin.angular_velocity[0] - 0.5).abs() < 1e-9, "{spin:?}");
    assert!(spin.angular_velocity[1].abs() < 1e-12 && spin.angular_velocity[2].abs() < 1e-12);
    // A command without orientation leaves it so.
    let position_only = Command {
        effector_count: 1,
        flags: COMMAND_ACTIVE,
        ..Command::default()
    };
    let (turn, why) = Turn::of(&position_only, 0, [0.0; 3], &limits(), 20.0, DT);
    assert_eq!((turn, why.any()), (free, false));
}

#[test]
fn once_commanded_a_free_wrist_comes_to_rest_where_it_is_not_back_at_the_script() {
    let mut spin = Spin::default();
    spin.step(Turn::Free { damping: 20.0 }, IDENTITY, DT);
    for _ in 0..500 {
        spin.step(Turn::Commanded([0.0, 2.0, 0.0]), IDENTITY, DT);
    }
    let at_release = spin.orientation.unwrap();
    assert!((spin.angular_velocity[1] - 1.0).abs() < 1e-9);
    let mut previous = spin.angular_velocity[1];
    for _ in 0..1000 {
        spin.step(Turn::Free { damping: 20.0 }, IDENTITY, DT);
        let w = spin.angular_velocity[1];
        assert!(w > 0.0 && w < previous, "braked, never reversed: {w}");
        previous = w;
    }
    // It coasts at most w0 / D = 0.05 rad past where it was let go, and stays off the script.
    let q = spin.orientation.unwrap();
    let coasted = norm(angular_error(q, at_release));
    assert!(coasted > 0.0 && coasted < 0.05 + 1e-9, "{coasted}");
    assert!(norm(angular_error(IDENTITY, q)) > 0.2, "{q:?}");
}
