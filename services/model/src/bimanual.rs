//! Demonstrations of the paper's three bimanual tasks (Section III, Figs. 5-7): clapping,
//! tracking a box, sweeping the floor, as a motion-capture session would give them.
//!
//! Each demonstration is one bimanual scene: two 3-D hands with orientations, the robot's upper
//! torso and a box moved on an S-shaped path from the robot's right to its left. One arm's
//! demos file holds that arm's hand positions and, as its three candidate frames, the box, the
//! torso and the other hand (`A` their rotation, `b` their position, per sample). The same seed
//! gives the same scenes for both arms, so the two files are one recording split per arm.
//!
//! World axes: x forward from the robot, y to its left, z up. Variation between demos is smooth
//! (per-demo constants and slow sums of sinusoids), so the data reads like a person's:
//! - clap (time input, K = 4): two claps in 2 s; where and in which direction the hands meet
//!   varies by decimetres, the hands' motion relative to each other does not;
//! - track (task input: the box position, K = 3): one continuous demonstration of 40 s; the
//!   box goes back and forth along its S, turning as it is carried; the right hand points at it
//!   (a fixed offset in the box frame) while it is on the right or in the centre, the left hand
//!   while it is on the left or in the centre, and an unused hand goes back to a rest pose in
//!   the torso frame;
//! - sweep (time input, K = 6): three strokes in 6 s holding a broom; where and in which
//!   direction the floor is swept varies in the horizontal plane, the heights (the broom on the
//!   floor, lifted on the way back) are the same in the torso frame in every demo, and the
//!   hands move together horizontally (the wrists' tilt varies between demos).
//!
//! With orientation ([`bimanual_demos_oriented`]) a demo also carries the hand's tool
//! orientation `q` (its local z axis the pointing axis): the hand's mocap rotation times a grip
//! fixed per hand and demo, a roll about the tool axis and a slow wobble of about a degree,
//! drawn from a generator of their own. The other hand's frame then turns with that hand's `q`
//! (the other arm's file's), as a robot measures its other wrist and a live `effector:N` frame
//! gives it; the positions, the inputs and the box and torso frames are those without. Tracking points the tool axis from the pointing pose at the box
//! (both hands with the box in the centre) and holds a rest orientation in the torso frame;
//! sweeping holds it along the broom, at the broom's angle to the floor; clapping along the
//! fingers. Every frame's A is a rotation.

use nalgebra::{UnitQuaternion, Vector3};
use skillspring_proto::quat;
use skillspring_proto::{Demo, DemosFile, FrameMatrix, FrameOffset, FrameSpec, InputKind};

use crate::rng::Rng;

/// The candidate frames of every arm, in the files' order (the paper's p = 1, 2, 3).
pub const FRAME_NAMES: [&str; 3] = ["box", "torso", "other_hand"];

/// One of the paper's three tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BimanualTask {
    Clap,
    Track,
    Sweep,
}

impl BimanualTask {
    /// K used in the paper.
    pub fn components(self) -> usize {
        match self {
            BimanualTask::Clap => 4,
            BimanualTask::Track => 3,
            BimanualTask::Sweep => 6,
        }
    }

    /// What drives the skill: time, or the box position (3 task variables) for tracking.
    pub fn input(self) -> InputKind {
        match self {
            BimanualTask::Track => InputKind::Task,
            BimanualTask::Clap | BimanualTask::Sweep => InputKind::Time,
        }
    }

    /// Demonstrations by default: tracking is learned from one continuous demonstration.
    pub fn default_demos(self) -> usize {
        match self {
            BimanualTask::Clap => 5,
            BimanualTask::Track => 1,
            BimanualTask::Sweep => 6,
        }
    }

    /// Sampling period and samples per demonstration.
    pub fn timing(self) -> (f64, usize) {
        match self {
            BimanualTask::Clap => (0.01, 200),
            BimanualTask::Track => (0.02, 2000),
            BimanualTask::Sweep => (0.01, 600),
        }
    }
}

/// Which arm's demos file to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arm {
    Left,
    Right,
}

impl Arm {
    /// The arm whose hand is this one's `other_hand` frame.
    pub fn other(self) -> Arm {
        match self {
            Arm::Left => Arm::Right,
            Arm::Right => Arm::Left,
        }
    }
}

/// A rigid pose: `world = rotation * local + position`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    rotation: UnitQuaternion<f64>,
    position: Vector3<f64>,
}

impl Pose {
    fn new(rotation: UnitQuaternion<f64>, position: Vector3<f64>) -> Self {
        Pose { rotation, position }
    }

    /// The world point of `local`.
    fn transform(&self, local: &Vector3<f64>) -> Vector3<f64> {
        self.position + self.rotation * local
    }
}

/// Everything a motion-capture system sees at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Scene {
    right: Pose,
    left: Pose,
    torso: Pose,
    box_pose: Pose,
}

impl Scene {
    /// The arm's hand and its candidate frames (box, torso, other hand).
    fn of(&self, arm: Arm) -> (Pose, [Pose; 3]) {
        let (hand, other) = match arm {
            Arm::Right => (self.right, self.left),
            Arm::Left => (self.left, self.right),
        };
        (hand, [self.box_pose, self.torso, other])
    }
}

fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

fn rotation(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(roll, pitch, yaw)
}

/// A slow, smooth perturbation: three sinusoids per axis between 0.1 and 0.5 Hz, each axis's
/// amplitudes summing to `amplitude`.
#[derive(Debug, Clone, PartialEq)]
struct Wobble {
    terms: Vec<(f64, Vector3<f64>, Vector3<f64>)>,
}

impl Wobble {
    fn new(rng: &mut Rng, amplitude: f64) -> Self {
        let terms = (0..3)
            .map(|_| {
                let omega = std::f64::consts::TAU * uniform(rng, 0.1, 0.5);
                let amp = Vector3::from_fn(|_, _| amplitude / 3.0 * uniform(rng, 0.5, 1.0));
                let phase = Vector3::from_fn(|_, _| uniform(rng, 0.0, std::f64::consts::TAU));
                (omega, amp, phase)
            })
            .collect();
        Wobble { terms }
    }

    fn at(&self, t: f64) -> Vector3<f64> {
        self.terms.iter().fold(Vector3::zeros(), |acc, (w, a, p)| {
            acc + a.component_mul(&Vector3::from_fn(|i, _| (w * t + p[i]).sin()))
        })
    }
}

/// The robot's upper torso: a pose per demo with a slight sway.
#[derive(Debug, Clone, PartialEq)]
struct Torso {
    base: Pose,
    sway: Wobble,
}

impl Torso {
    fn new(rng: &mut Rng) -> Self {
        let position = Vector3::new(
            uniform(rng, -0.04, 0.04),
            uniform(rng, -0.04, 0.04),
            uniform(rng, -0.02, 0.02),
        );
        Torso {
            base: Pose::new(rotation(0.0, 0.0, uniform(rng, -0.12, 0.12)), position),
            sway: Wobble::new(rng, 0.004),
        }
    }

    fn at(&self, t: f64) -> Pose {
        let s = self.sway.at(t);
        Pose::new(
            self.base.rotation * rotation(0.0, 0.0, 2.0 * s.z),
            self.base.position + Vector3::new(s.x, s.y, 0.0),
        )
    }
}

/// The box's S-shaped path in the torso frame, s = 0 on the robot's right, 1 on its left:
/// `(forward + bend sin(2 pi s), -half_width + 2 half_width s, height)`, turned by `yaw` and a
/// slow wobble.
#[derive(Debug, Clone, PartialEq)]
struct BoxPath {
    forward: f64,
    bend: f64,
    half_width: f64,
    height: f64,
    /// Roll and pitch, as the box is held.
    tilt: (f64, f64),
    yaw: f64,
    turn: Wobble,
    drift: Wobble,
}

impl BoxPath {
    /// A path for a demo in which the box plays no part: anywhere near the robot, any heading.
    fn distractor(rng: &mut Rng) -> Self {
        BoxPath {
            forward: uniform(rng, 0.45, 0.75),
            bend: uniform(rng, -0.15, 0.15),
            half_width: uniform(rng, 0.25, 0.45),
            height: uniform(rng, -0.45, 0.15),
            tilt: (uniform(rng, -0.4, 0.4), uniform(rng, -0.4, 0.4)),
            yaw: uniform(rng, -3.1, 3.1),
            turn: Wobble::new(rng, 0.6),
            drift: Wobble::new(rng, 0.05),
        }
    }

    fn at(&self, torso: &Pose, s: f64, t: f64) -> Pose {
        let drift = self.drift.at(t);
        let local = Vector3::new(
            self.forward + self.bend * (std::f64::consts::TAU * s).sin(),
            -self.half_width + 2.0 * self.half_width * s,
            self.height,
        ) + drift;
        Pose::new(
            torso.rotation
                * rotation(0.0, 0.0, self.yaw + self.turn.at(t).x)
                * rotation(self.tilt.0, self.tilt.1, 0.0),
            torso.transform(&local),
        )
    }
}

/// Minimum-jerk progress from 0 to 1 over [0, 1].
fn min_jerk(r: f64) -> f64 {
    let r = r.clamp(0.0, 1.0);
    r * r * r * (10.0 - 15.0 * r + 6.0 * r * r)
}

/// 0 below 0, 1 above 1, a cubic in between.
fn smoothstep(r: f64) -> f64 {
    let r = r.clamp(0.0, 1.0);
    r * r * (3.0 - 2.0 * r)
}

/// One clapping demonstration: where the hands meet (torso frame), the clap's direction.
#[derive(Debug, Clone, PartialEq)]
struct Clap {
    torso: Torso,
    box_path: BoxPath,
    centre: Vector3<f64>,
    yaw: f64,
    roll: f64,
    /// Hands' separation when open (m).
    open: f64,
    /// Time scale of this demo (about 1).
    pace: f64,
    drift: Wobble,
    jitter: [Wobble; 2],
    duration: f64,
}

impl Clap {
    fn new(rng: &mut Rng, duration: f64) -> Self {
        Clap {
            torso: Torso::new(rng),
            box_path: BoxPath::distractor(rng),
            centre: Vector3::new(
                uniform(rng, 0.22, 0.48),
                uniform(rng, -0.15, 0.15),
                uniform(rng, -0.15, 0.1),
            ),
            yaw: uniform(rng, -0.4, 0.4),
            roll: uniform(rng, -0.2, 0.2),
            open: uniform(rng, 0.29, 0.31),
            pace: uniform(rng, 0.99, 1.01),
            drift: Wobble::new(rng, 0.03),
            jitter: [Wobble::new(rng, 0.002), Wobble::new(rng, 0.002)],
            duration,
        }
    }

    fn at(&self, t: f64) -> Scene {
        let torso = self.torso.at(t);
        // Two claps: open at rest at 0, closed (2 cm apart) at a quarter and three quarters.
        let phase = 2.0 * std::f64::consts::TAU * self.pace * t / self.duration;
        let separation = 0.02 + (self.open - 0.02) * 0.5 * (1.0 + phase.cos());
        let left_rotation = torso.rotation * rotation(self.roll, 0.0, self.yaw);
        let centre = torso.transform(&(self.centre + self.drift.at(t)));
        // The left palm faces its local -y, towards the right hand, which faces back.
        let half = left_rotation * Vector3::new(0.0, 0.5 * separation, 0.0);
        let left = Pose::new(left_rotation, centre + half + self.jitter[0].at(t));
        let right_rotation = left_rotation * rotation(0.0, 0.0, std::f64::consts::PI);
        let right = Pose::new(right_rotation, centre - half + self.jitter[1].at(t));
        Scene {
            right,
            left,
            torso,
            box_pose: self.box_path.at(&torso, min_jerk(t / self.duration), t),
        }
    }
}

/// The continuous tracking demonstration: the box carried back and forth along its S.
#[derive(Debug, Clone, PartialEq)]
struct Track {
    torso: Torso,
    box_path: BoxPath,
    /// s(t) = (1 - cos theta(t)) / 2, theta = start + 2 pi t / period + 0.6 sin(2 pi t / beat + beat_phase).
    start: f64,
    period: f64,
    beat: f64,
    beat_phase: f64,
    jitter: [Wobble; 2],
}

/// Where a pointing hand is in the box frame (towards the robot, beside the box's centre).
const POINT_RIGHT: [f64; 3] = [-0.18, -0.06, 0.04];
const POINT_LEFT: [f64; 3] = [-0.18, 0.06, 0.04];
/// The comfortable rest poses in the torso frame.
const REST_RIGHT: [f64; 3] = [0.12, -0.22, -0.32];
const REST_LEFT: [f64; 3] = [0.12, 0.22, -0.32];
/// A hand points at the box while the box is on its side or in the centre (|y| < 0.1 in the
/// torso frame) and is fully at rest once the box is 0.2 beyond the centre on the other side.
const CENTRE_HALF_WIDTH: f64 = 0.1;
const SWITCH_WIDTH: f64 = 0.1;

impl Track {
    fn new(rng: &mut Rng) -> Self {
        Track {
            torso: Torso::new(rng),
            box_path: BoxPath {
                forward: uniform(rng, 0.45, 0.55),
                bend: uniform(rng, 0.06, 0.1) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
                half_width: uniform(rng, 0.36, 0.42),
                height: uniform(rng, -0.15, -0.05),
                tilt: (0.0, 0.0),
                yaw: 0.0,
                turn: Wobble::new(rng, 0.9),
                drift: Wobble::new(rng, 0.08),
            },
            start: uniform(rng, 0.0, std::f64::consts::TAU),
            period: uniform(rng, 11.0, 13.0),
            beat: uniform(rng, 15.0, 19.0),
            beat_phase: uniform(rng, 0.0, std::f64::consts::TAU),
            jitter: [Wobble::new(rng, 0.004), Wobble::new(rng, 0.004)],
        }
    }

    fn at(&self, t: f64) -> Scene {
        let tau = std::f64::consts::TAU;
        let torso = self.torso.at(t);
        let theta = self.start
            + tau * t / self.period
            + 0.6 * (tau * t / self.beat + self.beat_phase).sin();
        let box_pose = self.box_path.at(&torso, 0.5 * (1.0 - theta.cos()), t);
        let lateral = (torso.rotation.inverse() * (box_pose.position - torso.position)).y;
        let hand =
            |point: [f64; 3], rest: [f64; 3], rest_roll: f64, active: f64, jitter: &Wobble| {
                let pointing = box_pose.transform(&Vector3::from(point));
                let resting = torso.transform(&Vector3::from(rest));
                let rest_rotation = torso.rotation * rotation(rest_roll, 0.4, 0.0);
                Pose::new(
                    rest_rotation.slerp(&box_pose.rotation, active),
                    resting + (pointing - resting) * active + jitter.at(t),
                )
            };
        // Active (pointing) while the box is on this hand's side or in the centre.
        let right_active = smoothstep((CENTRE_HALF_WIDTH + SWITCH_WIDTH - lateral) / SWITCH_WIDTH);
        let left_active = smoothstep((lateral + CENTRE_HALF_WIDTH + SWITCH_WIDTH) / SWITCH_WIDTH);
        Scene {
            right: hand(POINT_RIGHT, REST_RIGHT, -0.3, right_active, &self.jitter[0]),
            left: hand(POINT_LEFT, REST_LEFT, 0.3, left_active, &self.jitter[1]),
            torso,
            box_pose,
        }
    }
}

/// One sweeping demonstration: where and in which direction the broom sweeps (torso frame).
#[derive(Debug, Clone, PartialEq)]
struct Sweep {
    torso: Torso,
    box_path: BoxPath,
    spot: (f64, f64),
    heading: f64,
    stroke: f64,
    /// Wrist tilts (roll, pitch) of the left and right hands.
    tilts: [(f64, f64); 2],
    drift: Wobble,
    jitter: [Wobble; 2],
    duration: f64,
}

/// The hands on the broom in the sweep's horizontal frame (x along the stroke), and their
/// heights in the torso frame: the left hand high on the handle, the right one low.
const BROOM_LEFT: [f64; 3] = [-0.08, 0.12, -0.08];
const BROOM_RIGHT: [f64; 3] = [0.07, -0.06, -0.34];
/// The broom is lifted this much on the way back.
const LIFT: f64 = 0.02;

impl Sweep {
    fn new(rng: &mut Rng, duration: f64) -> Self {
        let mut tilt = || (uniform(rng, -0.08, 0.08), uniform(rng, -0.08, 0.08));
        let tilts = [tilt(), tilt()];
        Sweep {
            torso: Torso::new(rng),
            box_path: BoxPath::distractor(rng),
            spot: (uniform(rng, 0.25, 0.6), uniform(rng, -0.22, 0.22)),
            heading: uniform(rng, -0.5, 0.5),
            stroke: uniform(rng, 0.24, 0.32),
            tilts,
            drift: Wobble::new(rng, 0.03),
            jitter: [Wobble::new(rng, 0.002), Wobble::new(rng, 0.002)],
            duration,
        }
    }

    fn at(&self, t: f64) -> Scene {
        let torso = self.torso.at(t);
        // Three strokes: forward on the floor, back lifted.
        let phase = 3.0 * std::f64::consts::TAU * t / self.duration;
        let along = 0.5 * self.stroke * (1.0 - phase.cos());
        let lift = if phase.sin() < 0.0 {
            LIFT * phase.sin().powi(4)
        } else {
            0.0
        };
        let sweep = rotation(0.0, 0.0, self.heading);
        let drift = self.drift.at(t);
        let hand = |on_broom: [f64; 3], tilt: (f64, f64), jitter: &Wobble| {
            let horizontal = sweep * Vector3::new(along + on_broom[0], on_broom[1], 0.0);
            let local = Vector3::new(
                self.spot.0 + drift.x + horizontal.x,
                self.spot.1 + drift.y + horizontal.y,
                on_broom[2] + lift,
            );
            Pose::new(
                torso.rotation * sweep * rotation(tilt.0, tilt.1, 0.0),
                torso.transform(&local) + jitter.at(t),
            )
        };
        Scene {
            right: hand(BROOM_RIGHT, self.tilts[1], &self.jitter[1]),
            left: hand(BROOM_LEFT, self.tilts[0], &self.jitter[0]),
            torso,
            box_pose: self.box_path.at(&torso, min_jerk(t / self.duration), t),
        }
    }
}

/// The rotation whose z axis is `z` and whose x axis is as near to up (+z) as that allows.
fn tool_along(z: Vector3<f64>) -> [f64; 4] {
    let z = z.normalize();
    let up = Vector3::z();
    let x = (up - z * up.dot(&z)).normalize();
    let y = z.cross(&x);
    // Row-major, the columns x, y, z.
    quat::quaternion_of(&[x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]])
}

/// `[x, y, z, w]` of a nalgebra rotation.
fn coords(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion().coords;
    [c.x, c.y, c.z, c.w]
}

/// How one demonstrator holds the tool in one demo: the task's grip, a roll about the tool
/// axis, and a slow wobble of a degree or so (human-like, smooth).
struct Tool {
    grip: [f64; 4],
    wobble: Wobble,
}

/// Half the largest roll about the tool axis (rad) and the wobble's amplitude (tangent units:
/// half an angle).
const ROLL: f64 = 0.15;
const WOBBLE: f64 = 0.006;

impl Tool {
    fn new(c: &Choreography, arm: Arm, rng: &mut Rng) -> Self {
        let roll = quat::exp([0.0, 0.0, uniform(rng, -ROLL, ROLL)]);
        Tool {
            grip: quat::mul(c.grip(arm), roll),
            wobble: Wobble::new(rng, WOBBLE),
        }
    }

    /// The tool's world orientation at `t` for the hand's mocap frame `hand`.
    fn at(&self, hand: &UnitQuaternion<f64>, t: f64) -> [f64; 4] {
        let u = self.wobble.at(t);
        quat::mul(
            quat::mul(coords(hand), self.grip),
            quat::exp([u.x, u.y, u.z]),
        )
    }
}

/// One demonstration's choreography.
#[derive(Debug, Clone, PartialEq)]
enum Choreography {
    Clap(Clap),
    Track(Track),
    Sweep(Sweep),
}

impl Choreography {
    fn new(task: BimanualTask, rng: &mut Rng) -> Self {
        let (dt, samples) = task.timing();
        let duration = dt * samples as f64;
        match task {
            BimanualTask::Clap => Choreography::Clap(Clap::new(rng, duration)),
            BimanualTask::Track => Choreography::Track(Track::new(rng)),
            BimanualTask::Sweep => Choreography::Sweep(Sweep::new(rng, duration)),
        }
    }

    fn at(&self, t: f64) -> Scene {
        match self {
            Choreography::Clap(c) => c.at(t),
            Choreography::Track(c) => c.at(t),
            Choreography::Sweep(c) => c.at(t),
        }
    }

    /// The hand's tool frame (its local z axis the pointing axis) in its mocap frame
    /// (`Pose::rotation`): a constant per hand, so the other hand's frame (A) and its tool
    /// orientation (q) differ by one fixed rotation, as with a marker body on the back of a hand.
    fn grip(&self, arm: Arm) -> [f64; 4] {
        let quarter = std::f64::consts::FRAC_PI_4;
        match (self, arm) {
            // The fingers point forward: the left hand's local x, the right hand's -x.
            (Choreography::Clap(_), Arm::Left) => quat::exp([0.0, quarter, 0.0]),
            (Choreography::Clap(_), Arm::Right) => quat::exp([0.0, -quarter, 0.0]),
            // Pointing at the box from the pointing pose, which is fixed in the box frame.
            (Choreography::Track(_), Arm::Right) => tool_along(-Vector3::from(POINT_RIGHT)),
            (Choreography::Track(_), Arm::Left) => tool_along(-Vector3::from(POINT_LEFT)),
            // Along the broom, from the high left hand to the low right one: a fixed direction
            // in the sweep's frame, which the hand's tilt turns away from.
            (Choreography::Sweep(c), arm) => {
                let tilt = c.tilts[if arm == Arm::Left { 0 } else { 1 }];
                let broom = Vector3::from(BROOM_RIGHT) - Vector3::from(BROOM_LEFT);
                quat::mul(
                    quat::conjugate(coords(&rotation(tilt.0, tilt.1, 0.0))),
                    tool_along(broom),
                )
            }
        }
    }
}

fn rotation_rows(q: &UnitQuaternion<f64>) -> Vec<Vec<f64>> {
    let m = q.to_rotation_matrix();
    (0..3)
        .map(|r| (0..3).map(|c| m[(r, c)]).collect())
        .collect()
}

/// The rotation matrix of `[x, y, z, w]`, by rows.
fn matrix_rows(q: [f64; 4]) -> Vec<Vec<f64>> {
    quat::rotation_matrix(q)
        .chunks(3)
        .map(<[f64]>::to_vec)
        .collect()
}

fn rows(v: &Vector3<f64>) -> Vec<f64> {
    v.iter().copied().collect()
}

/// `demos` demonstrations of `task` for `arm`: the hand's positions with their velocities and
/// accelerations (central differences of the continuous motion, 1 ms apart), the box, torso and
/// other-hand frames per sample, and for tracking the box position as the task input.
pub fn bimanual_demos(task: BimanualTask, arm: Arm, demos: usize, seed: u64) -> DemosFile {
    generate(task, arm, demos, seed, false)
}

/// [`bimanual_demos`] with the hand's orientation `q` too, and the other hand's frame turned
/// with that hand's `q` (the same positions): the tool axis (local z) points at the box in
/// tracking while the hand points, rests otherwise, lies along the broom in sweeping, and
/// points along the fingers in clapping.
pub fn bimanual_demos_oriented(task: BimanualTask, arm: Arm, demos: usize, seed: u64) -> DemosFile {
    generate(task, arm, demos, seed, true)
}

/// Seeds the orientations' own generator (one per arm: each hand wobbles its own way), so that
/// the positions' draws are those without orientation.
const ORIENTATION_SEED: u64 = 0x6f72_6965_6e74;

fn generate(task: BimanualTask, arm: Arm, demos: usize, seed: u64, oriented: bool) -> DemosFile {
    let (dt, samples) = task.timing();
    let mut rng = Rng::seed(seed);
    // The other arm's tool too: its q is this arm's other-hand frame (`frames`).
    let mut tool_rngs =
        [arm, arm.other()].map(|a| Rng::seed(seed ^ ORIENTATION_SEED ^ (a as u64 + 1)));
    const H: f64 = 1e-3;
    let demos = (0..demos)
        .map(|_| {
            let c = Choreography::new(task, &mut rng);
            let tools = [
                Tool::new(&c, arm, &mut tool_rngs[0]),
                Tool::new(&c, arm.other(), &mut tool_rngs[1]),
            ];
            let t: Vec<f64> = (1..=samples).map(|n| n as f64 * dt).collect();
            let scenes: Vec<(Pose, [Pose; 3])> = t.iter().map(|&t| c.at(t).of(arm)).collect();
            let hand = |t: f64| c.at(t).of(arm).0.position;
            let (mut dx, mut ddx) = (vec![], vec![]);
            for &tn in &t {
                let (before, now, after) = (hand(tn - H), hand(tn), hand(tn + H));
                dx.push(rows(&((after - before) / (2.0 * H))));
                ddx.push(rows(&((after - now * 2.0 + before) / (H * H))));
            }
            let tool_q = |tool: &Tool, pose: fn(&(Pose, [Pose; 3])) -> &Pose| -> Vec<[f64; 4]> {
                scenes
                    .iter()
                    .zip(&t)
                    .map(|(s, &t)| tool.at(&pose(s).rotation, t))
                    .collect()
            };
            let (q, other_q) = match oriented {
                true => (
                    Some(tool_q(&tools[0], |s| &s.0)),
                    Some(tool_q(&tools[1], |s| &s.1[OTHER_HAND])),
                ),
                false => (None, None),
            };
            Demo {
                q: q.map(|q| q.iter().map(|q| q.to_vec()).collect()),
                t: Some(t),
                x: scenes.iter().map(|s| rows(&s.0.position)).collect(),
                dx: Some(dx),
                ddx: Some(ddx),
                input: (task.input() == InputKind::Task)
                    .then(|| scenes.iter().map(|s| rows(&s.1[0].position)).collect()),
                frames: frames(&scenes, other_q.as_deref()),
            }
        })
        .collect();
    DemosFile {
        dt,
        frames: FRAME_NAMES.iter().map(|n| n.to_string()).collect(),
        demos,
    }
}

/// The index of the other hand's frame in [`FRAME_NAMES`].
const OTHER_HAND: usize = 2;

/// The candidate frames per sample: each pose's rotation and position, except that with
/// orientation the other hand's A is that hand's tool orientation (`other_q`), not its mocap
/// marker's: what a robot measures of its other wrist, and what a live `effector:N` frame gives.
fn frames(scenes: &[(Pose, [Pose; 3])], other_q: Option<&[[f64; 4]]>) -> Vec<FrameSpec> {
    (0..FRAME_NAMES.len())
        .map(|j| {
            let a = match other_q {
                Some(q) if j == OTHER_HAND => q.iter().map(|&q| matrix_rows(q)).collect(),
                _ => scenes
                    .iter()
                    .map(|s| rotation_rows(&s.1[j].rotation))
                    .collect(),
            };
            FrameSpec {
                a: FrameMatrix::Moving(a),
                b: FrameOffset::Moving(scenes.iter().map(|s| rows(&s.1[j].position)).collect()),
            }
        })
        .collect()
}
