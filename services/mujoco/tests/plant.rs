//! The two arms as a plant, in-process (no loop, no processes): holding, an unknown payload,
//! commanded accelerations, the torque limit, the start's IK, a diverged state.

use std::time::Instant;

use skillspring_joint_sim::limits::Clamped;
use skillspring_joint_sim::plant::{Drive, PeriodInput, Plant};
use skillspring_joint_sim::spin::Turn;

/// No orientation commanded: the wrists follow their targets (`wrists`).
const FREE: Turn = Turn::Free { damping: 20.0 };
use skillspring_mujoco::plant::{ArmsConfig, ArmsError, MujocoArms};
use skillspring_mujoco::scene::{test_assets, SceneConfig};
use skillspring_proto::quat::{angular_error, mul};

const DT: f64 = 1e-3;
const HOLD: Drive = Drive::Hold { damping: 20.0 };

fn config(payload: [f64; 2]) -> ArmsConfig {
    ArmsConfig {
        scene: SceneConfig {
            assets: test_assets(),
            base_offset: [0.0; 3],
            payload,
        },
        start: [[0.35, -0.25, -0.1], [0.35, 0.25, -0.1]],
        orientation: [None, None],
        teach: false,
        hold_damping: 20.0,
        apparent_mass: None,
        dt: DT,
    }
}

fn arms(payload: [f64; 2]) -> MujocoArms {
    MujocoArms::new(&config(payload)).unwrap()
}

/// Steps `n` periods with `drives` and no pushes; the clamps seen.
fn run(plant: &mut MujocoArms, drives: [Drive; 2], n: usize) -> Clamped {
    let mut seen = Clamped::default();
    let wrists = [[0.0, 0.0, 0.0, 1.0]; 2];
    for _ in 0..n {
        seen |= plant.step(PeriodInput {
            drives: &drives,
            turns: &[FREE; 2],
            forces: &[[0.0; 3]; 2],
            wrists: &wrists,
            dt: DT,
        });
    }
    seen
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn the_start_is_reached_by_ik() {
    let plant = arms([0.0; 2]);
    let start = config([0.0; 2]).start;
    for (e, start) in start.iter().enumerate() {
        let d = distance(plant.measured(e).position, *start);
        println!("effector {e}: {:.2} mm from its start", d * 1e3);
        assert!(d < 1e-3, "effector {e}: {d} m");
    }
}

#[test]
fn an_unreachable_start_is_refused_naming_the_effector_and_the_distance() {
    let mut c = config([0.0; 2]);
    c.start[1] = [2.0, 0.25, 0.0];
    let e = MujocoArms::new(&c).unwrap_err();
    assert!(
        matches!(&e, ArmsError::Unreachable(u) if u.effector == 1),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("effector 1 (left arm)") && text.contains("out of reach"),
        "{text}"
    );
    let ArmsError::Unreachable(u) = e else {
        unreachable!()
    };
    let distance = u.distance;
    // The arm reaches about 1 m from its shoulder: about 1 m is left.
    assert!(distance > 0.5, "{distance}");
}

#[test]
fn a_held_hand_sags_less_than_a_centimetre_in_two_seconds() {
    let mut plant = arms([0.0; 2]);
    let before = [plant.measured(0).position, plant.measured(1).position];
    let t = Instant::now();
    run(&mut plant, [HOLD; 2], 2000);
    println!(
        "step: {:.1} us a period",
        t.elapsed().as_secs_f64() * 1e6 / 2000.0
    );
    for (e, before) in before.iter().enumerate() {
        let d = distance(plant.measured(e).position, *before);
        println!("effector {e}: moved {:.3} mm in 2 s held", d * 1e3);
        assert!(d < 0.01, "effector {e}: {d} m");
    }
}

#[test]
fn with_half_a_kilo_the_controller_does_not_know_the_hold_keeps_the_hand_within_2_cm() {
    let mut plant = arms([0.5, 0.5]);
    let before = [plant.measured(0).position, plant.measured(1).position];
    run(&mut plant, [HOLD; 2], 2000);
    for (e, before) in before.iter().enumerate() {
        let d = distance(plant.measured(e).position, *before);
        println!(
            "effector {e}: 0.5 kg unknown, moved {:.2} mm in 2 s held",
            d * 1e3
        );
        assert!(d < 0.02, "effector {e}: {d} m");
        assert!(plant.measured(e).velocity.iter().all(|v| v.abs() < 1e-3));
    }
}

#[test]
fn a_commanded_acceleration_is_realised_at_the_hand() {
    let mut plant = arms([0.0; 2]);
    let a = [0.5, 0.3, -0.4];
    // The first 20 periods fade from the hold's torque to the command's (arm::SWITCH_TIME).
    let start = run(&mut plant, [Drive::Commanded(a), HOLD], 20);
    println!("the first 20 periods: {start:?}");
    let v0 = plant.measured(0).velocity;
    // Half a second more: the hand reaches about 0.35 m/s.
    let seen = run(&mut plant, [Drive::Commanded(a), HOLD], 500);
    let v = plant.measured(0).velocity;
    let mut worst = 0.0f64;
    for r in 0..3 {
        let realised = (v[r] - v0[r]) / 0.5;
        println!("axis {r}: commanded {} m/s^2, realised {realised:.4}", a[r]);
        worst = worst.max((realised - a[r]).abs());
    }
    assert!(worst < 0.02, "{worst} m/s^2 off");
    assert!(!seen.any(), "{seen:?}");
    // The held arm stayed put.
    assert!(plant.measured(1).velocity.iter().all(|v| v.abs() < 1e-3));
}

#[test]
fn switching_between_holds_and_commands_fades_within_the_torque_rate_limit() {
    let mut plant = arms([0.0; 2]);
    // 2 m/s^2: a step of several Nm at the first command; then a hold at 0.1 m/s, where the
    // hold's damping differs from the command by more again; then commands again. (Faster,
    // the hold's own deceleration changes its torque faster than the rate limit.)
    let command = Drive::Commanded([2.0, 1.0, -1.0]);
    let mut seen = run(&mut plant, [HOLD; 2], 100);
    seen |= run(&mut plant, [command, HOLD], 50);
    let v = plant.measured(0).velocity;
    let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    seen |= run(&mut plant, [HOLD; 2], 300);
    seen |= run(&mut plant, [command, HOLD], 100);
    let f = plant.figures()[0];
    println!("held at {speed:.2} m/s; {seen:?}; {f:?}");
    assert!(speed > 0.08, "{speed} m/s");
    assert!(!seen.any(), "{seen:?}");
    assert_eq!(f.limited_torque_rate, 0, "{f:?}");
    assert!(f.max_torque_rate > 100.0, "{f:?}");
}

/// The hand's speed along the push after 4 N along +y for 0.1 s, commanded to no
/// acceleration, with the apparent mass `mass` (None: the arm's own inertia).
fn push_response(mass: Option<f64>) -> f64 {
    let mut c = config([0.0; 2]);
    c.apparent_mass = mass;
    let mut plant = MujocoArms::new(&c).unwrap();
    let drives = [Drive::Commanded([0.0; 3]), HOLD];
    let wrists = [[0.0, 0.0, 0.0, 1.0]; 2];
    run(&mut plant, drives, 50);
    let v0 = plant.measured(0).velocity[1];
    for _ in 0..100 {
        plant.step(PeriodInput {
            drives: &drives,
            turns: &[FREE; 2],
            forces: &[[0.0, 4.0, 0.0], [0.0; 3]],
            wrists: &wrists,
            dt: DT,
        });
    }
    plant.measured(0).velocity[1] - v0
}

#[test]
fn with_an_apparent_mass_of_1_kg_a_push_moves_the_hand_as_it_would_1_kg() {
    // 4 N on 1 kg for 0.1 s: 0.4 m/s.
    let shaped = push_response(Some(1.0));
    let own = push_response(None);
    println!("after 4 N for 0.1 s: {shaped:.3} m/s at 1 kg apparent, {own:.3} m/s with the arm's own inertia");
    assert!((shaped - 0.4).abs() < 0.06, "{shaped} m/s");
    assert!(own < 0.25, "{own} m/s");
}

#[test]
fn a_command_beyond_the_torque_limits_is_clamped_and_flagged() {
    let mut plant = arms([0.0; 2]);
    // 1000 m/s^2 upwards: thousands of N at the hand, beyond 87 Nm at the shoulder.
    let seen = run(
        &mut plant,
        [Drive::Commanded([0.0, 0.0, 1000.0]), HOLD],
        150,
    );
    let f = plant.figures()[0];
    println!("{f:?}");
    assert!(seen.torque && seen.torque_rate, "{seen:?}");
    assert!(f.max_torque_ratio <= 1.0 + 1e-12, "{f:?}");
    assert!(f.max_torque_rate <= 1000.0 + 1e-6, "{f:?}");
    assert!(f.limited_torque > 0 && f.limited_torque_rate > 0, "{f:?}");
    // The other arm, held, was never clamped.
    let g = plant.figures()[1];
    assert_eq!((g.limited_torque, g.limited_torque_rate), (0, 0), "{g:?}");
}

#[test]
fn a_nan_in_the_state_faults_the_plant_and_freezes_it() {
    let mut plant = arms([0.0; 2]);
    run(&mut plant, [HOLD; 2], 10);
    let before = plant.measured(1).position;
    assert_eq!(plant.fault(), None);
    plant.sim_mut().qvel_mut()[3] = f64::NAN;
    run(&mut plant, [HOLD; 2], 1);
    let reason = plant.fault().expect("a fault");
    println!("fault: {reason}");
    run(&mut plant, [Drive::Commanded([1.0, 0.0, 0.0]); 2], 100);
    let after = plant.measured(1).position;
    assert!(after.iter().all(|x| x.is_finite()));
    assert!(distance(after, before) < 1e-6, "{before:?} -> {after:?}");
    assert_eq!(plant.report()["plant_fault"], reason);
}

/// Drives effector 0 towards +x (0.3 m/s), then holds it as the watchdog would: where it
/// comes to rest from the hold's start, and how far it moves in the 2 s after that.
fn stop_at_speed(payload: [f64; 2]) -> (f64, f64) {
    let mut plant = arms(payload);
    let mut speed = 0.0;
    for _ in 0..2000 {
        let v = plant.measured(0).velocity;
        speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if speed >= 0.3 {
            break;
        }
        run(&mut plant, [Drive::Commanded([1.5, 0.0, 0.0]), HOLD], 1);
    }
    assert!(speed >= 0.3, "{speed} m/s");
    let at_hold = plant.measured(0).position;
    run(&mut plant, [HOLD; 2], 500);
    let rest = plant.measured(0).position;
    run(&mut plant, [HOLD; 2], 2000);
    let end = plant.measured(0).position;
    let (stopped, drift) = (distance(rest, at_hold), distance(end, rest));
    println!(
        "payload {payload:?}: held at {speed:.2} m/s, at rest {:.1} mm from there, then moved {:.2} mm in 2 s",
        stopped * 1e3,
        drift * 1e3
    );
    (stopped, drift)
}

#[test]
fn a_hand_held_at_speed_comes_to_rest_within_5_cm_and_stays_there() {
    let (stopped, drift) = stop_at_speed([0.0; 2]);
    assert!(
        stopped < 0.05 && drift < 0.01,
        "{stopped} m, then {drift} m"
    );
}

#[test]
fn with_an_unknown_payload_a_hand_held_at_speed_stays_within_2_cm_of_its_rest() {
    let (stopped, drift) = stop_at_speed([0.5, 0.5]);
    assert!(
        stopped < 0.05 && drift < 0.02,
        "{stopped} m, then {drift} m"
    );
}

/// Pushes effector 0 with 4 N along +y for 0.5 s, then lets go for 1 s: how far it went
/// during the push, and after it.
fn pushed(teach: bool) -> (f64, f64) {
    let mut c = config([0.0; 2]);
    c.teach = teach;
    let mut plant = MujocoArms::new(&c).unwrap();
    let drive = Drive::Hold {
        damping: if teach { 5.0 } else { 20.0 },
    };
    let wrists = [[0.0, 0.0, 0.0, 1.0]; 2];
    let start = plant.measured(0).position;
    for k in 0..1500 {
        let force = if k < 500 { [0.0, 4.0, 0.0] } else { [0.0; 3] };
        plant.step(PeriodInput {
            drives: &[drive; 2],
            turns: &[FREE; 2],
            forces: &[force, [0.0; 3]],
            wrists: &wrists,
            dt: DT,
        });
        if k == 499 {
            let during = distance(plant.measured(0).position, start);
            let end_of_push = plant.measured(0).position;
            run(&mut plant, [drive; 2], 1000);
            let after = distance(plant.measured(0).position, end_of_push);
            println!(
                "teach {teach}: pushed {:.1} mm, then {:.1} mm after letting go",
                during * 1e3,
                after * 1e3
            );
            assert!(distance(plant.measured(1).position, c.start[1]) < 1e-3);
            return (during, after);
        }
    }
    unreachable!()
}

#[test]
fn in_teach_mode_a_push_moves_the_hand_and_it_stops_when_let_go() {
    let (during, after) = pushed(true);
    assert!(during > 0.03, "{during} m");
    // Let go at speed v, a hand under c = 5/s coasts about v / c more, then stops.
    assert!(after < during, "{after} m after {during} m");
}

#[test]
fn held_outside_teach_mode_a_push_barely_moves_the_hand() {
    let (during, _) = pushed(false);
    assert!(during < 0.02, "{during} m");
}

#[test]
fn the_wrist_turns_to_its_target_while_the_hand_stays() {
    let mut c = config([0.0; 2]);
    c.orientation = [Some([0.0, 0.0, 0.0, 1.0]); 2];
    let mut plant = MujocoArms::new(&c).unwrap();
    let start = plant.measured(0).position;
    // A fifth of a radian about each axis in turn.
    let h = 0.1f64;
    for target in [
        [h.sin(), 0.0, 0.0, h.cos()],
        [0.0, h.sin(), 0.0, h.cos()],
        [0.0, 0.0, h.sin(), h.cos()],
    ] {
        let wrists = [target; 2];
        for _ in 0..1500 {
            // A reproducer's hold of the hand where it started: a = kp (x0 - x) - kv v.
            let drives = [0, 1].map(|e| {
                let m = plant.measured(e);
                let at = if e == 0 { start } else { c.start[1] };
                Drive::Commanded(std::array::from_fn(|r| {
                    100.0 * (at[r] - m.position[r]) - 20.0 * m.velocity[r]
                }))
            });
            plant.step(PeriodInput {
                drives: &drives,
                turns: &[FREE; 2],
                forces: &[[0.0; 3]; 2],
                wrists: &wrists,
                dt: DT,
            });
        }
        let q = plant.measured(0).orientation.unwrap();
        let left = norm(angular_error(target, q));
        let moved = distance(plant.measured(0).position, start);
        println!(
            "target {target:?}: {left:.4} rad left, the hand {:.2} mm from its start",
            moved * 1e3
        );
        assert!(left < 0.01, "{left} rad");
        assert!(moved < 0.005, "{moved} m");
    }
}

#[test]
fn the_recorded_scene_loads_back_with_the_recorded_joints() {
    let dir = std::env::temp_dir().join(format!("skillspring-mujoco-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("run.jsonl");
    let mut plant = arms([0.0; 2]);
    plant.record_to(&file).unwrap();
    run(&mut plant, [Drive::Commanded([0.2, 0.0, 0.0]), HOLD], 100);
    drop(plant);
    let text = std::fs::read_to_string(&file).unwrap();
    let header: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    // Named relative to the recording's folder.
    let scene = dir.join(header["scene"].as_str().unwrap());
    let model = mujoco_rs::prelude::MjModel::from_xml(&scene).unwrap();
    assert_eq!(model.ffi().nq, 14);
    assert_eq!(header["nq"], 14);
    let joints = header["joints"].as_array().unwrap();
    assert_eq!(joints[0], "right_robot:panda0_joint1");
    assert_eq!(joints[7], "left_robot:panda0_joint1");
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["qpos"].as_array().unwrap().len(), 14);
    let _ = std::fs::remove_dir_all(&dir);
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// `angle` rad about `axis` (any length).
fn about(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let s = (angle / 2.0).sin() / norm(axis);
    [axis[0] * s, axis[1] * s, axis[2] * s, (angle / 2.0).cos()]
}

// The orientation command: a command's angular acceleration (the orientation spring of
// docs/method.md item 12, as a reproducer computes it from the measured orientation and
// angular velocity) applied through the whole hand's operational-space inertia turns the hand
// to the attractor while the hand stays where its position command holds it; a command
// without orientation after that keeps the orientation the skill left, not the wrist target.

/// Steps `periods` with each hand held at `at` (a = 100 (x0 - x) - 20 v) and, with
/// `targets`, turned by the orientation spring to them (kp 100, kv 20, within the limits);
/// the wrist targets are the identity throughout. Returns the largest angular velocity seen.
fn drive(
    plant: &mut MujocoArms,
    at: [[f64; 3]; 2],
    targets: Option<[[f64; 4]; 2]>,
    periods: usize,
) -> f64 {
    use clap::Parser;
    let args = skillspring_joint_sim::Args::try_parse_from(["skillspring-mujoco"]).unwrap();
    // joint-sim's default limits (Franka's Cartesian ones for the rotation).
    let limits = skillspring_joint_sim::Settings::from_args(args)
        .unwrap()
        .limits;
    let mut fastest = 0.0f64;
    for _ in 0..periods {
        let mut drives = [Drive::Hold { damping: 20.0 }; 2];
        let mut turns = [Turn::Free { damping: 20.0 }; 2];
        for e in 0..2 {
            let m = plant.measured(e);
            drives[e] = Drive::Commanded(std::array::from_fn(|r| {
                100.0 * (at[e][r] - m.position[r]) - 20.0 * m.velocity[r]
            }));
            fastest = fastest.max(norm(m.angular_velocity));
            if let Some(targets) = targets {
                let q = m
                    .orientation
                    .expect("an arm measures its hand's orientation");
                let err = angular_error(targets[e], q);
                let w = m.angular_velocity;
                let asked = [0, 1, 2].map(|r| 100.0 * err[r] - 20.0 * w[r]);
                let (alpha, _) = limits.clamp_angular(asked, w, DT);
                turns[e] = Turn::Commanded(alpha);
            }
        }
        plant.step(PeriodInput {
            drives: &drives,
            turns: &turns,
            forces: &[[0.0; 3]; 2],
            wrists: &[IDENTITY; 2],
            dt: DT,
        });
    }
    fastest
}

#[test]
fn a_commanded_orientation_turns_each_hand_to_its_attractor_while_the_hand_stays() {
    let mut c = config([0.0; 2]);
    c.orientation = [Some(IDENTITY); 2];
    let mut plant = MujocoArms::new(&c).unwrap();
    let at = [0, 1].map(|e| plant.measured(e).position);
    // From the start (the hand pointing down) to turns about each axis and a skew one, each
    // arm its own; all well away from the wrist target (the identity), and within the joints'
    // ranges (0.8 rad about z takes the right arm's wrist joint to its limit).
    for (right, left) in [
        (about([1.0, 0.0, 0.0], 0.5), about([0.0, 1.0, 0.0], -0.5)),
        (about([0.0, 0.0, 1.0], -0.6), about([0.0, 0.0, 1.0], -0.8)),
        (
            mul(about([0.0, 1.0, 0.0], 0.4), about([1.0, 1.0, 0.0], 0.6)),
            about([1.0, -1.0, 1.0], 0.7),
        ),
    ] {
        let targets = [right, left];
        let fastest = drive(&mut plant, at, Some(targets), 3000);
        for e in 0..2 {
            let m = plant.measured(e);
            let left = norm(angular_error(targets[e], m.orientation.unwrap())).to_degrees();
            let moved = distance(m.position, at[e]) * 1e3;
            println!(
                "arm {e} to {:?}: {left:.3} degrees left, the hand {moved:.2} mm from its \
                 place, at most {fastest:.2} rad/s",
                targets[e]
            );
            assert!(left < 3.0, "arm {e}: {left} degrees from {:?}", targets[e]);
            assert!(moved < 5.0, "arm {e}: {moved} mm");
            assert!(norm(m.angular_velocity) < 0.05, "arm {e}: {m:?}");
        }
        assert!(fastest <= 2.5 + 0.1, "{fastest} rad/s");
    }
    // Commands without orientation from here: each hand keeps the orientation the skill left
    // it at, not the wrist target.
    let last = [0, 1].map(|e| plant.measured(e).orientation.unwrap());
    drive(&mut plant, at, None, 1500);
    for (e, before) in last.iter().enumerate() {
        let q = plant.measured(e).orientation.unwrap();
        let drift = norm(angular_error(*before, q)).to_degrees();
        println!("arm {e}: {drift:.3} degrees after 1.5 s without an orientation command");
        assert!(drift < 3.0, "arm {e}: {drift} degrees");
        assert!(
            norm(angular_error(IDENTITY, q)) > 0.3,
            "arm {e}: back at the target"
        );
    }
}
