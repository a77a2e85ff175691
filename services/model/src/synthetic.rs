//! Synthetic demonstrations of "reach the goal frame along its x axis", for examples, tests
//! and benchmarks that must not depend on external data.
//!
//! Each demo moves from a start pose to a goal pose along a cubic Bezier curve whose last
//! segment lies on the goal's x axis, timed by a minimum-jerk profile (so it starts and ends at
//! rest). Frames: `start` (at the start position), `goal` (the goal pose) and, optionally,
//! `distractor`, a pose drawn at random in every demo that the motion ignores.

use nalgebra::{DMatrix, DVector, Rotation3, Unit, Vector3};
use skillspring_proto::quat::slerp;
use skillspring_proto::{
    Demo, DemosFile, FrameSpec, FramesFile, InitKind, InputKind, TrainingSettings,
};

use crate::frame::{frame_spec, Frame};
use crate::orientation::frame_quaternion;
use crate::rng::Rng;

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReachTask {
    /// D: 2 or 3.
    pub dim: usize,
    pub demos: usize,
    /// Samples per demo.
    pub samples: usize,
    pub dt: f64,
    /// Add the irrelevant third frame.
    pub distractor: bool,
    pub seed: u64,
}

impl Default for ReachTask {
    fn default() -> Self {
        ReachTask {
            dim: 3,
            demos: 6,
            samples: 200,
            dt: 0.01,
            distractor: true,
            seed: 1,
        }
    }
}

impl ReachTask {
    /// `demos` D-dimensional demos with the two frames that matter (start and goal) and no
    /// distractor; the other fields as [`Default`].
    pub fn two_frames(dim: usize, demos: usize) -> Self {
        ReachTask {
            dim,
            demos,
            distractor: false,
            ..ReachTask::default()
        }
    }
}

/// A situation of the task: where the start and the goal (and the distractor) are.
#[derive(Debug, Clone, PartialEq)]
pub struct ReachSituation {
    pub start: Frame,
    pub goal: Frame,
    pub distractor: Option<Frame>,
}

impl ReachSituation {
    pub fn frames(&self) -> Vec<Frame> {
        let mut f = vec![self.start.clone(), self.goal.clone()];
        f.extend(self.distractor.clone());
        f
    }

    /// The frames file of this situation.
    pub fn frames_file(&self) -> FramesFile {
        FramesFile {
            frames: self.frames().iter().map(frame_spec).collect(),
            input: None,
        }
    }
}

/// A rotation in D = 2 or 3 dimensions: angle `yaw` about z, plus small tilts in 3-D.
pub fn rotation(dim: usize, yaw: f64, tilt: (f64, f64)) -> DMatrix<f64> {
    if dim == 2 {
        let (s, c) = yaw.sin_cos();
        DMatrix::from_row_slice(2, 2, &[c, -s, s, c])
    } else {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 0.0, 0.0)), tilt.0)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), tilt.1);
        DMatrix::from_fn(3, 3, |i, j| r[(i, j)])
    }
}

fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

/// A random situation: start near the origin, goal 0.6-1 m away, facing roughly back to the start.
pub fn random_situation(dim: usize, distractor: bool, rng: &mut Rng) -> ReachSituation {
    let start_b = DVector::from_fn(dim, |_, _| uniform(rng, -0.1, 0.1));
    let heading = uniform(rng, -0.6, 0.6);
    let dist = uniform(rng, 0.6, 1.0);
    let mut goal_b = start_b.clone();
    goal_b[0] += dist * heading.cos();
    goal_b[1] += dist * heading.sin();
    if dim == 3 {
        goal_b[2] += uniform(rng, -0.2, 0.2);
    }
    let yaw = heading + uniform(rng, -0.8, 0.8);
    let tilt = (uniform(rng, -0.2, 0.2), uniform(rng, -0.2, 0.2));
    ReachSituation {
        start: Frame {
            a: rotation(dim, uniform(rng, -0.5, 0.5), (0.0, 0.0)),
            b: start_b,
        },
        goal: Frame {
            a: rotation(dim, yaw, tilt),
            b: goal_b,
        },
        distractor: distractor.then(|| Frame {
            a: rotation(
                dim,
                uniform(rng, -3.0, 3.0),
                (uniform(rng, -1.0, 1.0), uniform(rng, -1.0, 1.0)),
            ),
            b: DVector::from_fn(dim, |_, _| uniform(rng, -1.0, 1.0)),
        }),
    }
}

/// Minimum-jerk timing `s(r) = 10 r^3 - 15 r^4 + 6 r^5` and its first two derivatives.
fn min_jerk(r: f64) -> (f64, f64, f64) {
    let (r2, r3) = (r * r, r * r * r);
    (
        10.0 * r3 - 15.0 * r2 * r2 + 6.0 * r3 * r2,
        30.0 * r2 - 60.0 * r3 + 30.0 * r2 * r2,
        60.0 * r - 180.0 * r2 + 120.0 * r3,
    )
}

/// One row per sample.
pub type Rows = Vec<Vec<f64>>;

/// The demonstration of one situation: positions, velocities and accelerations, analytically.
pub fn reach_motion(situation: &ReachSituation, samples: usize, dt: f64) -> (Rows, Rows, Rows) {
    let p0 = situation.start.b.clone();
    let p3 = situation.goal.b.clone();
    let approach = situation.goal.a.column(0).into_owned();
    let p2 = &p3 - &approach * 0.3;
    let p1 = &p0 + (&p2 - &p0) * 0.3;
    let duration = samples as f64 * dt;
    let (mut x, mut dx, mut ddx) = (vec![], vec![], vec![]);
    for n in 1..=samples {
        let r = n as f64 / samples as f64;
        let (s, ds, dds) = min_jerk(r);
        let (ds, dds) = (ds / duration, dds / (duration * duration));
        let q = 1.0 - s;
        let b = &p0 * (q * q * q)
            + &p1 * (3.0 * q * q * s)
            + &p2 * (3.0 * q * s * s)
            + &p3 * (s * s * s);
        let db =
            (&p1 - &p0) * (3.0 * q * q) + (&p2 - &p1) * (6.0 * q * s) + (&p3 - &p2) * (3.0 * s * s);
        let ddb = (&p2 - &p1 * 2.0 + &p0) * (6.0 * q) + (&p3 - &p2 * 2.0 + &p1) * (6.0 * s);
        let v = &db * ds;
        let a = &ddb * (ds * ds) + &db * dds;
        x.push(b.iter().copied().collect());
        dx.push(v.iter().copied().collect());
        ddx.push(a.iter().copied().collect());
    }
    (x, dx, ddx)
}

/// Demonstrations of the reaching task in random situations.
pub fn reach_demos(task: &ReachTask) -> DemosFile {
    reach(task, false)
}

/// [`reach_demos`] (the same positions and frames) with the hand's orientation `q`, 3-D only:
/// "reach and turn to the goal frame", from the start frame's orientation to the goal frame's
/// by slerp on the same minimum-jerk timing as the position. `None` for D = 2.
pub fn reach_demos_oriented(task: &ReachTask) -> Option<DemosFile> {
    (task.dim == 3).then(|| reach(task, true))
}

/// The hand's orientation along a reach: the start frame's turned to the goal frame's.
fn reach_turn(situation: &ReachSituation, samples: usize) -> Rows {
    // The frames of `random_situation` are rotations by construction.
    let of = |a: &DMatrix<f64>| frame_quaternion(a).expect("a reach frame is a rotation");
    let (from, to) = (of(&situation.start.a), of(&situation.goal.a));
    (1..=samples)
        .map(|n| slerp(from, to, min_jerk(n as f64 / samples as f64).0).to_vec())
        .collect()
}

fn reach(task: &ReachTask, oriented: bool) -> DemosFile {
    let mut rng = Rng::seed(task.seed);
    let mut names = vec!["start".to_string(), "goal".to_string()];
    if task.distractor {
        names.push("distractor".into());
    }
    let demos = (0..task.demos)
        .map(|_| {
            let situation = random_situation(task.dim, task.distractor, &mut rng);
            let (x, dx, ddx) = reach_motion(&situation, task.samples, task.dt);
            Demo {
                q: oriented.then(|| reach_turn(&situation, task.samples)),
                t: Some((1..=task.samples).map(|n| n as f64 * task.dt).collect()),
                x,
                dx: Some(dx),
                ddx: Some(ddx),
                input: None,
                frames: situation.frames().iter().map(frame_spec).collect(),
            }
        })
        .collect();
    DemosFile {
        dt: task.dt,
        frames: names,
        demos,
    }
}

/// The pose `[o, 0.5 o^2]` the task-variable skill holds for the task variable o.
pub fn task_pose(o: f64) -> Vec<f64> {
    vec![o, 0.5 * o * o]
}

/// Demonstrations of a time-invariant 2-D skill driven by a task variable o (say an object's
/// height): the hand holds [`task_pose`] for o swept 3 times over about [-1, 1] (150 samples
/// at dt = 0.01, 1 cm of noise on o). Static samples (dx = ddx = 0), so the attractor is the
/// pose itself. `frames` gives a demo's frames from its values of o, named by `names`.
pub fn task_variable_demos(names: &[&str], frames: impl Fn(&[f64]) -> Vec<FrameSpec>) -> DemosFile {
    let mut rng = Rng::seed(3);
    let demos = (0..3)
        .map(|_| {
            let o: Vec<f64> = (0..150)
                .map(|n| -1.0 + 2.0 * n as f64 / 149.0 + 0.01 * rng.normal())
                .collect();
            Demo {
                q: None,
                t: None,
                x: o.iter().map(|&o| task_pose(o)).collect(),
                dx: Some(vec![vec![0.0, 0.0]; o.len()]),
                ddx: Some(vec![vec![0.0, 0.0]; o.len()]),
                input: Some(o.iter().map(|&o| vec![o]).collect()),
                frames: frames(&o),
            }
        })
        .collect();
    DemosFile {
        dt: 0.01,
        frames: names.iter().map(|&n| n.into()).collect(),
        demos,
    }
}

/// How the task-variable demos are trained: K components driven by the task variable,
/// started from k-means with seed 1.
pub fn task_variable_settings(components: usize) -> TrainingSettings {
    TrainingSettings {
        input: InputKind::Task,
        init: InitKind::Kmeans,
        seed: 1,
        ..TrainingSettings::with_components(components)
    }
}
