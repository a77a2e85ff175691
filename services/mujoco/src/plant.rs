//! The two arms as joint-sim's `Plant` ([`MujocoArms`]): per period each arm's torques from
//! its drive (`arm.rs`) on the controller's nominal model, the pushes as forces on the hand
//! bodies (`xfrc_applied`, at the hand site), one `mj_step` of the simulated model (1 ms),
//! then the nominal model brought to the new state (qpos and qvel copied, `mj_forward`): the
//! hands as measured (site position, orientation, `J_pos dq`) and next period's `M`, bias and
//! `J` all come from it. The simulated model differs from the nominal one only by the
//! `--payload` masses, which the controller therefore does not know.
//!
//! Divergence: a MuJoCo warning during a step (its counters in `mjData.warning`, e.g. a bad
//! qacc reset) or a non-finite qacc faults the plant (`fault()`): the simulation is put back
//! to the last good state at rest and frozen there; the loop holds both arms.
//! No allocation per period: every buffer is allocated at construction, MuJoCo's arena with
//! its data.

use std::sync::Arc;

use mujoco_rs::mujoco_c::{mj_forward, mj_fullM, mj_jacSite, mj_step, mju_mat2Quat};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use skillspring_joint_sim::limits::Clamped;
use skillspring_joint_sim::plant::{Drive, Measured, PeriodInput, Plant};
use skillspring_joint_sim::spin::Turn;

use crate::arm::{ArmControl, ArmFigures, ArmModel, Jac, Mat7, Vec7};
use crate::ik;
use crate::record::{Recorder, Snapshot};
use crate::scene::{self, SceneConfig, SceneError, JOINTS, PREFIXES};

/// What the arms are built from.
#[derive(Debug, Clone)]
pub struct ArmsConfig {
    pub scene: SceneConfig,
    /// Each hand's start position (m) and orientation (x, y, z, w), world frame. No
    /// orientation (no --orientation nor --wrist): the IK picks the hand's orientation, and
    /// the rotational spring holds that one instead of the wrist script's.
    pub start: [[f64; 3]; 2],
    pub orientation: [Option<[f64; 4]>; 2],
    /// Teach mode: holds are gravity compensation and light damping only.
    pub teach: bool,
    /// The hold's damping (1/s, `--hold-damping`) for an arm the robot does not drive.
    pub hold_damping: f64,
    /// The hands' apparent mass to external forces (kg, `--apparent-mass`); `None`: the
    /// arm's own operational-space inertia (`arm.rs`).
    pub apparent_mass: Option<f64>,
    /// The loop's period (s): must be the model's timestep.
    pub dt: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum ArmsError {
    #[error("{0}")]
    Scene(#[from] SceneError),
    #[error("the control period ({dt} s) must be the simulation's timestep ({timestep} s): give --period-us {}", (timestep * 1e6).round())]
    Period { dt: f64, timestep: f64 },
    #[error("{0}")]
    Unreachable(Box<Unreachable>),
}

/// A start the IK did not reach.
#[derive(Debug, thiserror::Error)]
#[error(
    "effector {effector} ({arm} arm): the start {position:?}{} is out of reach: the closest \
     pose found is {distance:.3} m and {angle:.3} rad from it (its base is at {base:?}; \
     --start, --orientation, --base-offset)",
    orientation.map(|q| format!(" with orientation {q:?}")).unwrap_or_default()
)]
pub struct Unreachable {
    pub effector: usize,
    pub arm: &'static str,
    pub position: [f64; 3],
    pub orientation: Option<[f64; 4]>,
    pub distance: f64,
    pub angle: f64,
    pub base: [f64; 3],
}

/// One arm's indices in the models.
#[derive(Debug, Clone, Copy)]
struct ArmIndex {
    /// Its first qpos and dof (the same: hinges only).
    dof: usize,
    site: usize,
    /// The body pushes act on.
    hand_body: usize,
}

/// The two arms.
pub struct MujocoArms {
    sim_model: Arc<MjModel>,
    nominal_model: Arc<MjModel>,
    sim: MjData<Arc<MjModel>>,
    nominal: MjData<Arc<MjModel>>,
    arms: [ArmIndex; 2],
    control: [ArmControl; 2],
    /// Each arm's dynamics at the current state (from the nominal model).
    models: [ArmModel; 2],
    measured: [Measured; 2],
    /// Preallocated: the full inertia (nv x nv) and a site Jacobian (3 x nv twice).
    full_m: Vec<f64>,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    /// The last good state (qpos, qvel), restored on a fault.
    good_qpos: Vec<f64>,
    warnings: i64,
    fault: Option<&'static str>,
    hold_damping: f64,
    /// Each arm's own wrist target when it has none from the loop (`ArmsConfig::orientation`).
    own_wrist: [Option<[f64; 4]>; 2],
    /// The smallest distance between the two hands (m).
    min_hand_distance: f64,
    snapshot: Option<Arc<Snapshot>>,
    /// Stopped (and its file flushed) when the plant is dropped.
    recorder: Option<Recorder>,
    spec_xml: Option<String>,
}

// SAFETY: MjData<Arc<MjModel>> is Send (the wrapper's impl); the rest is plain data. The plant
// lives on one thread at a time (the loop's).
impl std::fmt::Debug for MujocoArms {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoArms")
            .field("measured", &self.measured)
            .field("fault", &self.fault)
            .finish()
    }
}

/// A rotation matrix (row-major) as a quaternion (x, y, z, w).
pub fn mat_to_quat(mat: &[f64; 9]) -> [f64; 4] {
    let mut q = [0.0; 4];
    // SAFETY: both point to arrays of the sizes MuJoCo reads and writes.
    unsafe { mju_mat2Quat(&mut q, mat) };
    [q[1], q[2], q[3], q[0]]
}

fn warning_count<M: ModelType>(data: &MjData<M>) -> i64 {
    data.ffi().warning.iter().map(|w| w.number as i64).sum()
}

impl MujocoArms {
    /// Builds the scene twice (simulated, with the payload; nominal, without), puts each
    /// hand at its start by IK, and holds there.
    pub fn new(config: &ArmsConfig) -> Result<Self, ArmsError> {
        crate::quiet_mujoco_warnings();
        let sim_scene = scene::build(&config.scene)?;
        let nominal_scene = scene::build(&SceneConfig {
            payload: [0.0, 0.0],
            ..config.scene.clone()
        })?;
        let timestep = sim_scene.model.ffi().opt.timestep;
        if (config.dt - timestep).abs() > 1e-12 {
            return Err(ArmsError::Period {
                dt: config.dt,
                timestep,
            });
        }
        let spec_xml = sim_scene.spec.save_xml_string(1 << 20).ok();
        let sim_model = Arc::new(sim_scene.model);
        let nominal_model = Arc::new(nominal_scene.model);
        let nv = nominal_model.ffi().nv as usize;
        let arms = [0, 1].map(|e| index(&nominal_model, PREFIXES[e]));
        let mut nominal = MjData::new(Arc::clone(&nominal_model));
        reach_starts(&mut nominal, &arms, config)?;
        let mut sim = MjData::new(Arc::clone(&sim_model));
        sim.qpos_mut().copy_from_slice(nominal.qpos());
        // SAFETY: each MjData with its own model.
        unsafe { mj_forward(sim_model.ffi(), sim.ffi_mut()) };
        let mut plant = MujocoArms {
            good_qpos: nominal.qpos().to_vec(),
            warnings: warning_count(&sim),
            sim,
            nominal,
            sim_model,
            nominal_model,
            arms,
            control: [ArmControl::new(Vec7::zeros(), Vec7::zeros(), config.teach); 2],
            models: [ArmModel {
                q: Vec7::zeros(),
                dq: Vec7::zeros(),
                mass: Mat7::identity(),
                bias: Vec7::zeros(),
                jac: Jac::zeros(),
                orientation: [0.0, 0.0, 0.0, 1.0],
            }; 2],
            measured: [Measured::default(); 2],
            full_m: vec![0.0; nv * nv],
            jacp: vec![0.0; 3 * nv],
            jacr: vec![0.0; 3 * nv],
            fault: None,
            own_wrist: [None; 2],
            hold_damping: config.hold_damping,
            min_hand_distance: f64::INFINITY,
            snapshot: None,
            recorder: None,
            spec_xml,
        };
        plant.measure();
        for e in 0..2 {
            let m = &plant.models[e];
            plant.control[e] = ArmControl::new(m.q, m.bias, config.teach);
            plant.control[e].apparent_mass = config.apparent_mass;
            if config.orientation[e].is_none() {
                plant.own_wrist[e] = Some(m.orientation);
            }
        }
        Ok(plant)
    }

    /// The simulated state's qpos (the recorder's source, and tests').
    pub fn qpos(&self) -> &[f64] {
        self.sim.qpos()
    }

    /// Joint names in qpos order.
    pub fn joint_names(&self) -> Vec<String> {
        let model = self.sim.model();
        (0..model.ffi().njnt as usize)
            .map(|j| {
                model
                    .id_to_name(MjtObjBase::mjOBJ_JOINT, j)
                    .unwrap_or_default()
                    .to_string()
            })
            .collect()
    }

    /// Records the joint positions to `file` from now on (`record.rs`), and the scene beside it.
    pub fn record_to(&mut self, file: &std::path::Path) -> std::io::Result<()> {
        let snapshot = Arc::new(Snapshot::new(self.sim.qpos().len()));
        snapshot.write_at(self.sim.ffi().time, self.sim.qpos());
        let xml = self
            .spec_xml
            .as_deref()
            .ok_or_else(|| std::io::Error::other("MuJoCo could not write the scene as MJCF"))?;
        self.recorder = Some(Recorder::start(
            file,
            xml,
            &self.joint_names(),
            Arc::clone(&snapshot),
        )?);
        self.snapshot = Some(snapshot);
        Ok(())
    }

    /// For tests: the simulated state, to break it.
    pub fn sim_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.sim
    }

    /// Brings the nominal model to the simulated state; each arm's dynamics and hand.
    fn measure(&mut self) {
        let nv = self.full_m.len().isqrt();
        self.nominal.qpos_mut().copy_from_slice(self.sim.qpos());
        self.nominal.qvel_mut().copy_from_slice(self.sim.qvel());
        let model = &self.nominal_model;
        // SAFETY: the nominal data with its own model; full_m holds nv x nv, jacp and jacr
        // 3 x nv (allocated at construction for this model); the site ids exist.
        unsafe {
            mj_forward(model.ffi(), self.nominal.ffi_mut());
            mj_fullM(model.ffi(), self.nominal.ffi(), self.full_m.as_mut_ptr());
        }
        for e in 0..2 {
            let arm = self.arms[e];
            // SAFETY: as above.
            unsafe {
                mj_jacSite(
                    model.ffi(),
                    self.nominal.ffi(),
                    self.jacp.as_mut_ptr(),
                    self.jacr.as_mut_ptr(),
                    arm.site as i32,
                )
            };
            let d = arm.dof;
            let (full_m, jacp, jacr) = (&self.full_m, &self.jacp, &self.jacr);
            let m = &mut self.models[e];
            m.mass = Mat7::from_fn(|r, c| full_m[(d + r) * nv + d + c]);
            m.jac = Jac::from_fn(|r, c| {
                if r < 3 {
                    jacp[r * nv + d + c]
                } else {
                    jacr[(r - 3) * nv + d + c]
                }
            });
            m.q = Vec7::from_column_slice(&self.nominal.qpos()[d..d + JOINTS]);
            m.dq = Vec7::from_column_slice(&self.nominal.qvel()[d..d + JOINTS]);
            // The model's own joint damping is known to it: compensated with the bias.
            let bias = &self.nominal.qfrc_bias()[d..d + JOINTS];
            let passive = &self.nominal.qfrc_passive()[d..d + JOINTS];
            m.bias = Vec7::from_fn(|i, _| bias[i] - passive[i]);
            m.orientation = mat_to_quat(&self.nominal.site_xmat()[arm.site]);
            let v = m.jac * m.dq;
            self.measured[e] = Measured {
                position: self.nominal.site_xpos()[arm.site],
                velocity: [v[0], v[1], v[2]],
                orientation: Some(m.orientation),
                angular_velocity: [v[3], v[4], v[5]],
            };
        }
        let (a, b) = (self.measured[0].position, self.measured[1].position);
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        self.min_hand_distance = self.min_hand_distance.min(d);
    }

    /// Whether the step just taken went wrong.
    fn diverged(&self) -> Option<&'static str> {
        if warning_count(&self.sim) > self.warnings {
            return Some("MuJoCo warned during a step (the simulation diverged)");
        }
        if !self.sim.qacc().iter().all(|a| a.is_finite()) {
            return Some("a non-finite joint acceleration (the simulation diverged)");
        }
        None
    }
}

/// Puts each arm of `nominal` at its start by inverse kinematics (the orientation too, or as
/// near it as the position allows, with a warning), or says which start is out of reach.
fn reach_starts(
    nominal: &mut MjData<Arc<MjModel>>,
    arms: &[ArmIndex; 2],
    config: &ArmsConfig,
) -> Result<(), ArmsError> {
    let bases = scene::base_positions(config.scene.base_offset);
    for (e, arm) in arms.iter().enumerate() {
        let (start, orientation) = (config.start[e], config.orientation[e]);
        let mut solution = ik::solve(nominal, arm.dof, arm.site, start, orientation, 1.0);
        if !solution.reached() && orientation.is_some() {
            let first = ik::solve(
                nominal,
                arm.dof,
                arm.site,
                start,
                orientation,
                ik::POSITION_FIRST,
            );
            if first.reached_position() {
                tracing::warn!(
                    effector = e,
                    turn_rad = first.orientation_error,
                    "the start orientation is out of reach at the start position: the \
                     hand starts this far from it, and its wrist spring turns it towards \
                     it from there"
                );
                solution = first;
            }
        }
        if !solution.reached_position() {
            return Err(ArmsError::Unreachable(Box::new(Unreachable {
                effector: e,
                arm: ["right", "left"][e],
                position: config.start[e],
                orientation: config.orientation[e],
                distance: solution.position_error,
                angle: solution.orientation_error,
                base: bases[e],
            })));
        }
    }
    Ok(())
}

/// An arm's indices: its joint 1's dof, its hand site and body.
fn index(model: &MjModel, prefix: &str) -> ArmIndex {
    let joint = model
        .name_to_id(
            MjtObjBase::mjOBJ_JOINT,
            &format!("{prefix}robot:panda0_joint1"),
        )
        .expect("the scene names its joints");
    let site = model
        .name_to_id(MjtObjBase::mjOBJ_SITE, &format!("{prefix}hand"))
        .expect("the scene names its sites");
    let hand_body = model
        .name_to_id(MjtObjBase::mjOBJ_BODY, &format!("{prefix}panda0_hand"))
        .expect("the scene names its bodies");
    // SAFETY: joint < njnt.
    let dof = unsafe { *model.ffi().jnt_dofadr.add(joint) } as usize;
    ArmIndex {
        dof,
        site,
        hand_body,
    }
}

impl Plant for MujocoArms {
    fn measured(&self, e: usize) -> Measured {
        self.measured[e]
    }

    fn step(&mut self, input: PeriodInput<'_>) -> Clamped {
        let mut clamped = Clamped::default();
        if self.fault.is_some() {
            return clamped;
        }
        for e in 0..2 {
            // An arm the robot does not drive (one effector) holds.
            let drive = input.drives.get(e).copied().unwrap_or(Drive::Hold {
                damping: self.hold_damping,
            });
            let wrist = match self.own_wrist[e] {
                Some(own) => own,
                None => input.wrists.get(e).copied().unwrap_or([0.0, 0.0, 0.0, 1.0]),
            };
            let turn = input.turns.get(e).copied().unwrap_or(Turn::Free {
                damping: self.hold_damping,
            });
            let (tau, why) = self.control[e].torque(&self.models[e], drive, turn, wrist, input.dt);
            clamped |= why;
            let arm = self.arms[e];
            self.sim.ctrl_mut()[e * JOINTS..(e + 1) * JOINTS].copy_from_slice(tau.as_slice());
            let force = input.forces.get(e).copied().unwrap_or([0.0; 3]);
            // The push acts at the hand site: its moment about the hand body's centre of mass.
            let r = {
                let s = self.nominal.site_xpos()[arm.site];
                let c = self.nominal.xipos()[arm.hand_body];
                [s[0] - c[0], s[1] - c[1], s[2] - c[2]]
            };
            let moment = [
                r[1] * force[2] - r[2] * force[1],
                r[2] * force[0] - r[0] * force[2],
                r[0] * force[1] - r[1] * force[0],
            ];
            self.sim.xfrc_applied_mut()[arm.hand_body] = [
                force[0], force[1], force[2], moment[0], moment[1], moment[2],
            ];
        }
        let model = &self.sim_model;
        // SAFETY: the simulated data with its own model.
        unsafe { mj_step(model.ffi(), self.sim.ffi_mut()) };
        if let Some(reason) = self.diverged() {
            self.fault = Some(reason);
            self.sim.qpos_mut().copy_from_slice(&self.good_qpos);
            self.sim.qvel_mut().iter_mut().for_each(|v| *v = 0.0);
            // SAFETY: as above.
            unsafe { mj_forward(model.ffi(), self.sim.ffi_mut()) };
        } else {
            self.good_qpos.copy_from_slice(self.sim.qpos());
        }
        self.measure();
        if let Some(snapshot) = &self.snapshot {
            snapshot.write_at(self.sim.ffi().time, self.sim.qpos());
        }
        clamped
    }

    fn fault(&self) -> Option<&'static str> {
        self.fault
    }

    fn report(&self) -> serde_json::Map<String, serde_json::Value> {
        let arms: Vec<serde_json::Value> = self
            .control
            .iter()
            .enumerate()
            .map(|(e, c)| {
                let mut v = serde_json::to_value(c.figures).unwrap_or_default();
                if let Some(o) = v.as_object_mut() {
                    o.insert("arm".into(), ["right", "left"][e].into());
                }
                v
            })
            .collect();
        let mut map = serde_json::Map::new();
        map.insert("arms".into(), arms.into());
        map.insert("min_hand_distance_m".into(), self.min_hand_distance.into());
        if let Some(reason) = self.fault {
            map.insert("plant_fault".into(), reason.into());
        }
        map
    }
}

impl MujocoArms {
    /// Each arm's figures so far.
    pub fn figures(&self) -> [ArmFigures; 2] {
        [self.control[0].figures, self.control[1].figures]
    }
}
