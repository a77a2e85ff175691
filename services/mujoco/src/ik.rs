//! The start posture: inverse kinematics of one arm's hand site to a start pose (position and
//! orientation), damped least squares from a few seed postures, inside the joint ranges. Runs
//! once at construction (allocates, logs nothing).

use mujoco_rs::mujoco_c::{mj_forward, mj_jacSite};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use nalgebra::{SMatrix, SVector};

use crate::arm::{Jac, Vec6, Vec7, CONTROL_RANGES as JOINT_RANGES};
use crate::scene::{JOINTS, JOINT_OFFSETS};
use skillspring_proto::quat::angular_error;

/// A start pose within this of the target is reached (m, rad).
pub const POSITION_TOLERANCE: f64 = 1e-3;
pub const ORIENTATION_TOLERANCE: f64 = 1e-2;
/// A start whose orientation is out of reach where its position is not: the position first
/// (the orientation's error weighs this much), the orientation as near as it can then be.
pub const POSITION_FIRST: f64 = 0.01;

/// Seeds in Franka's joint angles (the package's joints 6 and 7 are shifted, see `scene`),
/// joint 1 turned towards the target: elbow bent with the hand forward at shoulder height,
/// lower, pointing down, the wrist flipped (joint 5 near a half turn), reaching far.
const SEEDS: [[f64; JOINTS]; 10] = [
    [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785],
    [0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785],
    [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
    [0.0, 0.5, 0.0, -1.2, 0.0, 1.7, 0.785],
    [0.0, -0.5, 0.0, -2.5, 2.6, 1.3, 0.0],
    [0.0, -0.5, 0.0, -2.5, -2.6, 1.3, 0.0],
    [0.0, 0.8, 0.0, -0.8, 0.0, 1.0, 0.785],
    [0.0, -1.2, 0.0, -2.8, 0.0, 2.8, 0.785],
    [0.0, -1.0, 0.0, -2.9, 0.0, 3.5, 0.785],
    [0.0, 0.0, 0.0, -2.9, 0.0, 3.0, 0.785],
];

/// Where the IK ended: the joint angles and what was left of the error.
#[derive(Debug, Clone, Copy)]
pub struct Solution {
    pub q: Vec7,
    pub position_error: f64,
    pub orientation_error: f64,
}

impl Solution {
    /// The position is reached, whatever the orientation.
    pub fn reached_position(&self) -> bool {
        self.position_error <= POSITION_TOLERANCE
    }

    pub fn reached(&self) -> bool {
        self.position_error <= POSITION_TOLERANCE && self.orientation_error <= ORIENTATION_TOLERANCE
    }
}

/// One arm's IK on `data` (its other arm's joints left as they are): the arm's qpos from
/// `dof` on, its hand site `site`; position (m) and orientation (x, y, z, w; `None`: any),
/// world frame; the orientation's error weighs `weight` (1: as much as the position's, in
/// rad per m; less: the position first, the orientation as near as it then can be).
pub fn solve<M: ModelType>(
    data: &mut MjData<M>,
    dof: usize,
    site: usize,
    position: [f64; 3],
    orientation: Option<[f64; 4]>,
    weight: f64,
) -> Solution {
    let mut best: Option<Solution> = None;
    // The arm's base: its first joint's anchor.
    let base = data.xanchor()[joint_of(data, dof)];
    let azimuth = (position[1] - base[1]).atan2(position[0] - base[0]);
    // Every seed: of the postures that reach the pose, the one furthest from its joints'
    // limits (the start posture is the nullspace's too); else the closest.
    for seed in SEEDS {
        let mut q = Vec7::from_fn(|i, _| seed[i] + JOINT_OFFSETS[i]);
        q[0] += azimuth;
        clamp(&mut q);
        let s = descend(data, dof, site, q, position, orientation, weight);
        let better = match best {
            None => true,
            Some(b) if s.reached() && b.reached() => margin(&s.q) > margin(&b.q),
            Some(b) => {
                s.reached() as u8 > b.reached() as u8
                    || (!b.reached()
                        && s.position_error + 0.1 * s.orientation_error
                            < b.position_error + 0.1 * b.orientation_error)
            }
        };
        if better {
            best = Some(s);
        }
    }
    let best = best.expect("at least one seed");
    set(data, dof, &best.q);
    best
}

/// The smallest distance of a joint from its range's ends, as a share of the range.
pub fn margin(q: &Vec7) -> f64 {
    (0..JOINTS)
        .map(|i| {
            let [lo, hi] = JOINT_RANGES[i];
            (q[i] - lo).min(hi - q[i]) / (hi - lo)
        })
        .fold(f64::INFINITY, f64::min)
}

/// The joint whose dof is `dof`.
fn joint_of<M: ModelType>(data: &MjData<M>, dof: usize) -> usize {
    let m = data.model().ffi();
    (0..m.njnt as usize)
        // SAFETY: j < njnt.
        .find(|&j| unsafe { *m.jnt_dofadr.add(j) } as usize == dof)
        .unwrap_or(0)
}

fn clamp(q: &mut Vec7) {
    for i in 0..JOINTS {
        let [lo, hi] = JOINT_RANGES[i];
        q[i] = q[i].clamp(lo + 0.1, hi - 0.1);
    }
}

fn set<M: ModelType>(data: &mut MjData<M>, dof: usize, q: &Vec7) {
    data.qpos_mut()[dof..dof + JOINTS].copy_from_slice(q.as_slice());
    data.qvel_mut().iter_mut().for_each(|v| *v = 0.0);
    // SAFETY: model and data are the pair MjData holds.
    unsafe { mj_forward(data.model().ffi(), data.ffi_mut()) };
}

/// The hand's pose error and Jacobian at `q`.
fn error_at<M: ModelType>(
    data: &mut MjData<M>,
    dof: usize,
    site: usize,
    q: &Vec7,
    position: [f64; 3],
    orientation: Option<[f64; 4]>,
) -> (Vec6, Jac) {
    set(data, dof, q);
    let nv = data.model().ffi().nv as usize;
    let (mut jacp, mut jacr) = (vec![0.0; 3 * nv], vec![0.0; 3 * nv]);
    // SAFETY: jacp and jacr hold 3 x nv; site < nsite.
    unsafe {
        mj_jacSite(
            data.model().ffi(),
            data.ffi(),
            jacp.as_mut_ptr(),
            jacr.as_mut_ptr(),
            site as i32,
        )
    };
    let jac = Jac::from_fn(|r, c| {
        if r < 3 {
            jacp[r * nv + dof + c]
        } else {
            jacr[(r - 3) * nv + dof + c]
        }
    });
    let x = data.site_xpos()[site];
    let q_now = crate::plant::mat_to_quat(&data.site_xmat()[site]);
    let Some(orientation) = orientation else {
        let e = Vec6::new(
            position[0] - x[0],
            position[1] - x[1],
            position[2] - x[2],
            0.0,
            0.0,
            0.0,
        );
        let mut jac = jac;
        jac.fixed_rows_mut::<3>(3).fill(0.0);
        return (e, jac);
    };
    let rot = angular_error(orientation, q_now);
    let e = Vec6::new(
        position[0] - x[0],
        position[1] - x[1],
        position[2] - x[2],
        rot[0],
        rot[1],
        rot[2],
    );
    (e, jac)
}

fn descend<M: ModelType>(
    data: &mut MjData<M>,
    dof: usize,
    site: usize,
    mut q: Vec7,
    position: [f64; 3],
    orientation: Option<[f64; 4]>,
    weight: f64,
) -> Solution {
    let lambda2 = 1e-3;
    let mut e = Vec6::zeros();
    for _ in 0..500 {
        let mut jac;
        (e, jac) = error_at(data, dof, site, &q, position, orientation);
        if e.fixed_rows::<3>(0).norm() < POSITION_TOLERANCE * 0.1
            && e.fixed_rows::<3>(3).norm() < ORIENTATION_TOLERANCE * 0.1
        {
            break;
        }
        let unweighted = e;
        e.fixed_rows_mut::<3>(3).scale_mut(weight);
        jac.fixed_rows_mut::<3>(3).scale_mut(weight);
        let jjt = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * lambda2;
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = jac.transpose() * inv;
        // Towards the middle of the ranges in the nullspace: away from the limits.
        let centre = Vec7::from_fn(|i, _| 0.5 * (JOINT_RANGES[i][0] + JOINT_RANGES[i][1]));
        let null = (SMatrix::<f64, JOINTS, JOINTS>::identity() - pinv * jac) * (centre - q) * 0.05;
        let mut dq: SVector<f64, JOINTS> = pinv * e + null;
        e = unweighted;
        let norm = dq.norm();
        if norm > 0.2 {
            dq *= 0.2 / norm;
        }
        q += dq;
        for i in 0..JOINTS {
            let [lo, hi] = JOINT_RANGES[i];
            q[i] = q[i].clamp(lo + 0.06, hi - 0.06);
        }
    }
    Solution {
        q,
        position_error: e.fixed_rows::<3>(0).norm(),
        orientation_error: e.fixed_rows::<3>(3).norm(),
    }
}
