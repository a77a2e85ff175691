//! The paper's tasks with the hand's orientation (`bimanual_demos_oriented`, `skill synth
//! --orientation`), checked against geometry computed here from the files' own positions and
//! frames:
//! - the positions, inputs and the box and torso frames are those without orientation: `q` is
//!   added, and the other hand's frame turns with that hand's `q`;
//! - tracking: while the box is on a hand's side, and for both hands while it is in the centre,
//!   the hand's local z axis is within 15° of the direction from the hand to the box; at rest
//!   the hand holds one orientation in the torso frame;
//! - sweeping: both hands' z axes lie along the broom (from the left hand to the right one, the
//!   two arms' files of one seed) and hold its angle to the floor;
//! - every q is unit and turns by at most 0.1 rad between samples, every frame's A is a
//!   rotation, and the other hand's frame is that hand's q (the other arm's file's, one seed);
//! - reach (`reach_demos_oriented`, 3-D): the same positions, q from the start frame's
//!   orientation to the goal frame's.

use nalgebra::DMatrix;
use skillspring_model::bimanual::{
    bimanual_demos, bimanual_demos_oriented, Arm, BimanualTask, FRAME_NAMES,
};
use skillspring_model::orientation::frame_quaternion;
use skillspring_model::synthetic::{reach_demos, reach_demos_oriented, ReachTask};
use skillspring_proto::quat::{angular_error, conjugate, mul, rotate};
use skillspring_proto::{Demo, DemosFile, FrameMatrix, FrameOffset};

const BOX: usize = 0;
const TORSO: usize = 1;
const OTHER_HAND: usize = 2;
const TASKS: [BimanualTask; 3] = [BimanualTask::Clap, BimanualTask::Track, BimanualTask::Sweep];
const ARMS: [Arm; 2] = [Arm::Left, Arm::Right];

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn sub(a: &[f64], b: &[f64]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The angle (rad) between two directions.
fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
    (dot / (norm(a) * norm(b))).clamp(-1.0, 1.0).acos()
}

/// The angle (rad) of the rotation between two orientations, q and −q alike.
fn turn(a: [f64; 4], b: [f64; 4]) -> f64 {
    norm(angular_error(a, b))
}

fn quat(row: &[f64]) -> [f64; 4] {
    [row[0], row[1], row[2], row[3]]
}

fn q(demo: &Demo) -> Vec<[f64; 4]> {
    demo.q
        .as_ref()
        .expect("oriented demos carry q")
        .iter()
        .map(|r| quat(r))
        .collect()
}

/// Frame j's A (as a matrix) and b at sample n.
fn frame_at(demo: &Demo, j: usize, n: usize) -> (DMatrix<f64>, Vec<f64>) {
    let a = match &demo.frames[j].a {
        FrameMatrix::Constant(a) => a,
        FrameMatrix::Moving(a) => &a[n],
    };
    let b = match &demo.frames[j].b {
        FrameOffset::Constant(b) => b.clone(),
        FrameOffset::Moving(b) => b[n].clone(),
    };
    (DMatrix::from_fn(3, 3, |r, c| a[r][c]), b)
}

/// The box's lateral offset from the torso (its y in the torso frame), at sample n.
fn lateral(demo: &Demo, n: usize) -> f64 {
    let (torso_a, torso_b) = frame_at(demo, TORSO, n);
    let (_, box_b) = frame_at(demo, BOX, n);
    let d = sub(&box_b, &torso_b);
    (0..3).map(|i| torso_a[(i, 1)] * d[i]).sum()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn oriented(task: BimanualTask, arm: Arm, seed: u64) -> DemosFile {
    bimanual_demos_oriented(task, arm, task.default_demos(), seed)
}

#[test]
fn orientation_adds_q_and_changes_nothing_else() {
    for task in TASKS {
        for arm in ARMS {
            let plain = bimanual_demos(task, arm, 2, 7);
            let mut with = bimanual_demos_oriented(task, arm, 2, 7);
            assert!(plain.demos.iter().all(|d| d.q.is_none()));
            for (d, p) in with.demos.iter_mut().zip(&plain.demos) {
                assert_eq!(d.q.as_ref().map(Vec::len), Some(d.x.len()), "{task:?}");
                d.q = None;
                // The other hand's frame is turned (the next test), its position is the same.
                assert_eq!(d.frames[OTHER_HAND].b, p.frames[OTHER_HAND].b, "{task:?}");
                d.frames[OTHER_HAND].a = p.frames[OTHER_HAND].a.clone();
            }
            assert_eq!(
                plain, with,
                "{task:?} {arm:?}: positions, inputs, the box and torso frames identical"
            );
        }
    }
}

#[test]
fn every_q_is_unit_and_smooth_and_every_frame_a_rotation() {
    for task in TASKS {
        for arm in ARMS {
            let file = oriented(task, arm, 3);
            let mut largest: f64 = 0.0;
            for (i, demo) in file.demos.iter().enumerate() {
                let q = q(demo);
                for (n, q) in q.iter().enumerate() {
                    let size = norm([q[0], q[1], q[2]]).hypot(q[3]);
                    assert!(
                        (size - 1.0).abs() < 1e-9,
                        "{task:?} demo {i} sample {n}: |q| {size}"
                    );
                }
                for w in q.windows(2) {
                    largest = largest.max(turn(w[1], w[0]));
                }
                for (j, name) in FRAME_NAMES.iter().enumerate() {
                    for n in 0..demo.x.len() {
                        let (a, _) = frame_at(demo, j, n);
                        if let Err(e) = frame_quaternion(&a) {
                            panic!("{task:?} demo {i} frame {name} sample {n}: {e}");
                        }
                    }
                }
            }
            println!(
                "{task:?} {arm:?}: largest turn between samples {:.2}°",
                largest.to_degrees()
            );
            // Slower than 5 rad/s at 50 Hz (tracking), 10 rad/s at 100 Hz: no jumps.
            assert!(largest < 0.1, "{task:?} {arm:?}: a jump of {largest} rad");
        }
    }
}

#[test]
fn the_other_hand_frame_is_that_hands_q() {
    for task in TASKS {
        for (arm, other) in [(Arm::Right, Arm::Left), (Arm::Left, Arm::Right)] {
            let (mine, theirs) = (oriented(task, arm, 5), oriented(task, other, 5));
            let plain = bimanual_demos(task, arm, task.default_demos(), 5);
            let (mut worst, mut marker) = (0.0f64, f64::INFINITY);
            for ((d, o), p) in mine.demos.iter().zip(&theirs.demos).zip(&plain.demos) {
                for n in 0..d.x.len() {
                    let a = frame_quaternion(&frame_at(d, OTHER_HAND, n).0).unwrap();
                    worst = worst.max(turn(a, q(o)[n]));
                    // Not the mocap marker's rotation, which the frame has without orientation.
                    let m = frame_quaternion(&frame_at(p, OTHER_HAND, n).0).unwrap();
                    marker = marker.min(turn(m, q(o)[n]));
                }
            }
            assert!(
                worst < 1e-9,
                "{task:?} {arm:?}: {worst} rad from the other q"
            );
            assert!(
                marker > 0.05,
                "{task:?} {arm:?}: the marker within {marker} rad"
            );
        }
    }
}

#[test]
fn tracking_hands_point_at_the_box_on_their_side_and_rest_otherwise() {
    let z = [0.0, 0.0, 1.0];
    for arm in ARMS {
        let file = oriented(BimanualTask::Track, arm, 1);
        let demo = &file.demos[0];
        let q = q(demo);
        // The hand's side: the box's torso-frame y below -0.1 (right) or above 0.1 (left).
        let side = if arm == Arm::Right { -1.0 } else { 1.0 };
        let (mut on_side, mut centre, mut rest) = (vec![], vec![], vec![]);
        for (n, &qn) in q.iter().enumerate() {
            let (_, box_b) = frame_at(demo, BOX, n);
            let off = angle(rotate(qn, z), sub(&box_b, &demo.x[n]));
            let y = lateral(demo, n) * side;
            if y > 0.1 {
                on_side.push(off);
            } else if y > -0.1 {
                centre.push(off);
            } else if y < -0.25 {
                let torso = frame_quaternion(&frame_at(demo, TORSO, n).0).unwrap();
                rest.push(mul(conjugate(torso), qn));
            }
        }
        let deg = |v: &[f64]| v.iter().fold(0.0_f64, |m, x| m.max(*x)).to_degrees();
        println!(
            "track {arm:?}: on its side {} samples, worst {:.1}°, median {:.1}°; centre {} samples, worst {:.1}°; at rest {} samples",
            on_side.len(),
            deg(&on_side),
            median(on_side.clone()).to_degrees(),
            centre.len(),
            deg(&centre),
            rest.len()
        );
        assert!(on_side.len() > 200 && centre.len() > 100 && rest.len() > 100);
        assert!(
            deg(&on_side) < 15.0,
            "{arm:?} on its side: {:.1}°",
            deg(&on_side)
        );
        assert!(
            deg(&centre) < 15.0,
            "{arm:?} in the centre: {:.1}°",
            deg(&centre)
        );
        let spread = rest.iter().map(|r| turn(*r, rest[0])).fold(0.0, f64::max);
        assert!(
            spread < 0.07,
            "{arm:?} at rest turns {spread} rad in the torso frame"
        );
    }
}

#[test]
fn sweeping_hands_hold_the_broom_angle() {
    let (left, right) = (
        oriented(BimanualTask::Sweep, Arm::Left, 2),
        oriented(BimanualTask::Sweep, Arm::Right, 2),
    );
    let (z, up) = ([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]);
    for (i, (l, r)) in left.demos.iter().zip(&right.demos).enumerate() {
        for (hand, demo) in [("left", l), ("right", r)] {
            let q = q(demo);
            let (mut along, mut tilt) = (0.0_f64, vec![]);
            for (n, &qn) in q.iter().enumerate() {
                let axis = rotate(qn, z);
                along = along.max(angle(axis, sub(&r.x[n], &l.x[n])));
                tilt.push(angle(axis, up));
            }
            let (lo, hi) = tilt
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), t| (lo.min(*t), hi.max(*t)));
            println!(
                "sweep demo {i} {hand}: off the broom by at most {:.1}°, its angle to the vertical {:.1}-{:.1}°",
                along.to_degrees(),
                lo.to_degrees(),
                hi.to_degrees()
            );
            assert!(
                along.to_degrees() < 5.0,
                "demo {i} {hand}: {along} rad off the broom"
            );
            assert!(
                (hi - lo).to_degrees() < 4.0,
                "demo {i} {hand}: the angle swings {lo}-{hi}"
            );
        }
    }
}

#[test]
fn reach_turns_from_the_start_frame_to_the_goal_frame() {
    const START: usize = 0;
    const GOAL: usize = 1;
    let task = ReachTask::default();
    let plain = reach_demos(&task);
    let mut with = reach_demos_oriented(&task).expect("3-D");
    for (i, demo) in with.demos.iter().enumerate() {
        let q = q(demo);
        let n = q.len() - 1;
        let start = frame_quaternion(&frame_at(demo, START, 0).0).unwrap();
        let goal = frame_quaternion(&frame_at(demo, GOAL, 0).0).unwrap();
        let first = turn(q[0], start);
        assert!(
            first < 1e-3,
            "demo {i}: {first} rad from the start frame at the first sample"
        );
        assert!(
            turn(q[n], goal) < 1e-9,
            "demo {i}: ends at the goal frame's orientation"
        );
        let largest = q.windows(2).map(|w| turn(w[1], w[0])).fold(0.0, f64::max);
        let whole = turn(goal, start);
        // Minimum jerk peaks at 1.875 times the mean rate.
        assert!(
            largest <= 1.875 * whole / n as f64 + 1e-9,
            "demo {i}: {largest} of {whole}"
        );
    }
    for d in &mut with.demos {
        d.q = None;
    }
    assert_eq!(plain, with);
    let planar = ReachTask { dim: 2, ..task };
    assert!(
        reach_demos_oriented(&planar).is_none(),
        "no quaternion in 2-D"
    );
}
