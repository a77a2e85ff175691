//! The scene: two Franka Panda arms built in code (MjSpec) from the Panda model that the
//! gymnasium-robotics package installs (`envs/assets/kitchen_franka/franka_assets`, Apache-2.0;
//! never copied into this repository), reworked for torque control:
//!
//! - a torque motor per joint (gear 1, ctrl = torque), limited to Franka's 87 Nm (joints 1-4)
//!   and 12 Nm (joints 5-7); the package's position servos are not loaded at all;
//! - joint damping 0.5 Nm s/rad and armature 0.1 kg m^2 on every joint (MuJoCo Menagerie's
//!   panda has 1 and 0.1; the package's 100 / 10 are a servo's), 1 ms timestep, gravity on;
//! - the fingers removed: the hand is rigid;
//! - the links' masses, centres of mass and inertia tensors are Franka's published ones (the
//!   franka_description values MuJoCo Menagerie's panda.xml uses), not the meshes'. The
//!   package's link6 and link7 are built with `euler` attributes where the standard frames
//!   have a quarter turn about x; the two frames differ by a turn about the joint's own axis
//!   (1.57 rad for joint 6, 0.7854 rad for joint 7), so the link frames are the standard ones
//!   at a shifted joint angle: the inertials apply unchanged and joints 6 and 7 get Franka's
//!   ranges shifted by those angles ([`JOINT_RANGES`]);
//! - the hand body (0.73 kg, Menagerie's) fixed to the flange, and a site `hand` at the
//!   fingertip centre (0.21 m from link7's origin, the package's `end_effector` site) whose
//!   frame is the wrist's: at the identity orientation the hand points down (its approach
//!   axis the site's -z, Franka's usual end-effector pose) with the fingers closing along y
//!   (the left hand's site a half turn about that axis from the right's: see
//!   `hand_site_quat`);
//! - no contact at all (`<flag contact="disable"/>`): hand-to-hand contact is not modelled
//!   (the clap's hands pass through each other), and the plant reports the smallest distance
//!   between the two hands so that a run shows how close they came.
//!
//! Effector 0 is the right arm (prefix `right_`, base at y = -0.25 m), effector 1 the left
//! (`left_`, y = +0.25 m), as in `skill synth --arm right|left`. Both bases face +x, at
//! [`DEFAULT_BASE`]'s x and z (m, the tasks' torso frame): 0.25 m behind the torso frame and
//! 0.4 m below it, so that the shoulders (0.333 m above the bases) are level with the torso
//! frame and every hand position of `skill synth --task clap|track` is 0.4-0.75 m from its
//! shoulder and in front of it, away from the axis of joint 1 and the folded elbow (0.4 m
//! further forward and 0.1 m lower, the tracking's rest poses were above the bases, where the
//! elbow folds to its stop). The sweep reaches 0.99 m forward, out of reach from there: its
//! example moves both bases 0.4 m forward and 0.1 m down (`--base-offset 0.4,0,-0.1`, the
//! robot stepped up to the table), where its farthest point is 0.96 m from the right shoulder.
//! Optionally a payload: a point mass at each hand site that the controller's (nominal)
//! model does not have.

use std::path::{Path, PathBuf};

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::{MjSpec, MjsBody, MjtLimited};

/// The arms' name prefixes, by effector.
pub const PREFIXES: [&str; 2] = ["right_", "left_"];
/// Joints per arm.
pub const JOINTS: usize = 7;
/// Franka's torque limits (Nm).
pub const TORQUE_LIMITS: [f64; JOINTS] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
/// Franka's joint velocity limits (rad/s).
pub const VELOCITY_LIMITS: [f64; JOINTS] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// The package's turns of link6 and link7 about their joints (its `euler` attributes' last
/// angles, as written there: 1.57, not pi/2).
const LINK6_TURN: f64 = 1.57;
#[allow(clippy::approx_constant)]
const LINK7_TURN: f64 = 0.7854;
/// The package's joint 6 and 7 angles minus the standard ones (see the module doc).
pub const JOINT_OFFSETS: [f64; JOINTS] = [0.0, 0.0, 0.0, 0.0, 0.0, -LINK6_TURN, -LINK7_TURN];
/// Franka's joint ranges (rad) in this model's joint angles (joints 6 and 7 shifted by
/// [`JOINT_OFFSETS`]).
pub const JOINT_RANGES: [[f64; 2]; JOINTS] = [
    [-2.8973, 2.8973],
    [-1.7628, 1.7628],
    [-2.8973, 2.8973],
    [-3.0718, -0.0698],
    [-2.8973, 2.8973],
    [-0.0175 - LINK6_TURN, 3.7525 - LINK6_TURN],
    [-2.8973 - LINK7_TURN, 2.8973 - LINK7_TURN],
];
/// Joint damping (Nm s/rad) and armature (kg m^2), every joint.
pub const JOINT_DAMPING: f64 = 0.5;
pub const JOINT_ARMATURE: f64 = 0.1;
/// The simulation's timestep (s): one step per control period.
pub const TIMESTEP: f64 = 1e-3;
/// The bases' distance from the torso frame's x-z plane (m).
pub const BASE_Y: f64 = 0.25;
/// The bases' default position other than y (m, torso frame): x, z.
pub const DEFAULT_BASE: [f64; 3] = [-0.25, 0.0, -0.40];

/// Franka's inertials of links 1-7: mass (kg), centre of mass (m, link frame), inertia about
/// it (kg m^2: xx, yy, zz, xy, xz, yz), as in franka_description and Menagerie's panda.xml.
const LINK_INERTIALS: [(f64, [f64; 3], [f64; 6]); JOINTS] = [
    (
        4.970684,
        [0.003875, 0.002081, -0.04762],
        [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169],
    ),
    (
        0.646926,
        [-0.003141, -0.02872, 0.003495],
        [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704],
    ),
    (
        3.228604,
        [0.027518, 0.039252, -0.066502],
        [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805],
    ),
    (
        3.587895,
        [-0.05317, 0.104419, 0.027454],
        [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641],
    ),
    (
        1.225946,
        [-0.011953, 0.041065, -0.038437],
        [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229],
    ),
    (
        1.666555,
        [0.060149, -0.014117, -0.010517],
        [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341],
    ),
    (
        0.735522,
        [0.010517, -0.004252, 0.061597],
        [
            0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741,
        ],
    ),
];

/// The hand site's position on link7 (m): the fingertip centre.
pub const HAND_SITE_Z: f64 = 0.21;

/// What the scene is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// The package's `franka_assets` directory.
    pub assets: PathBuf,
    /// Added to both bases' default position (m).
    pub base_offset: [f64; 3],
    /// A point mass at each arm's hand (kg; 0: none).
    pub payload: [f64; 2],
}

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error(
        "cannot find the Franka Panda model of gymnasium-robotics: {0}; install it \
         (pip install gymnasium-robotics) or give --franka-assets DIR (or \
         SKILLSPRING_FRANKA_ASSETS), DIR being .../gymnasium_robotics/envs/assets/kitchen_franka/franka_assets"
    )]
    NoAssets(String),
    #[error("the Franka Panda model in {dir}: {message}")]
    Model { dir: PathBuf, message: String },
}

/// Where the package is, relative to the gymnasium_robotics package directory.
const ASSETS_IN_PACKAGE: &str = "envs/assets/kitchen_franka/franka_assets";

/// The assets directory: `flag` (`--franka-assets`), else `SKILLSPRING_FRANKA_ASSETS`, else
/// the gymnasium_robotics package that `python3` on PATH, then `.venv/bin/python`, imports.
pub fn find_assets(flag: Option<&Path>) -> Result<PathBuf, SceneError> {
    find_assets_with(flag, &[Path::new("python3"), Path::new(".venv/bin/python")])
}

/// [`find_assets`] asking these Pythons in turn.
pub fn find_assets_with(flag: Option<&Path>, pythons: &[&Path]) -> Result<PathBuf, SceneError> {
    let check = |dir: PathBuf, how: &str| -> Result<PathBuf, String> {
        if dir.join("chain.xml").is_file() && dir.join("assets.xml").is_file() {
            // Absolute: MuJoCo resolves the included files and meshes against it, from
            // wherever the model's own directory is.
            std::fs::canonicalize(&dir).map_err(|e| format!("{how}: {}: {e}", dir.display()))
        } else {
            Err(format!(
                "{how}: {} has no chain.xml and assets.xml",
                dir.display()
            ))
        }
    };
    if let Some(dir) = flag {
        return check(dir.to_path_buf(), "--franka-assets").map_err(SceneError::NoAssets);
    }
    if let Some(dir) = std::env::var_os("SKILLSPRING_FRANKA_ASSETS") {
        return check(PathBuf::from(dir), "SKILLSPRING_FRANKA_ASSETS")
            .map_err(SceneError::NoAssets);
    }
    let mut tried = Vec::new();
    for python in pythons {
        let python = python.display().to_string();
        let out = std::process::Command::new(&python)
            .args([
                "-c",
                "import gymnasium_robotics, os; print(os.path.dirname(gymnasium_robotics.__file__))",
            ])
            .stderr(std::process::Stdio::null())
            .output();
        match out {
            Ok(o) if o.status.success() => {
                let package = String::from_utf8_lossy(&o.stdout).trim().to_string();
                match check(Path::new(&package).join(ASSETS_IN_PACKAGE), &python) {
                    Ok(dir) => return Ok(dir),
                    Err(e) => tried.push(e),
                }
            }
            Ok(_) => tried.push(format!("{python} cannot import gymnasium_robotics")),
            Err(e) => tried.push(format!("{python}: {e}")),
        }
    }
    Err(SceneError::NoAssets(format!(
        "no --franka-assets, no SKILLSPRING_FRANKA_ASSETS; {}",
        tried.join("; ")
    )))
}

/// One arm as the package defines it, under a body `base`.
fn arm_spec(assets: &Path, arm: usize) -> Result<MjSpec, String> {
    let a = assets.display();
    let xml = format!(
        r#"<mujoco><compiler angle="radian" inertiafromgeom="auto" inertiagrouprange="3 5"/><include file="{a}/assets.xml"/><worldbody><body name="base"><include file="{a}/chain.xml"/></body></worldbody></mujoco>"#
    );
    let mut spec = MjSpec::from_xml_string(&xml).map_err(|e| e.to_string())?;
    // The scene's, so that attaching it is no conflict (MuJoCo would warn).
    spec.option_mut().timestep = TIMESTEP;
    spec.set_nuser_actuator(-1).map_err(|e| e.to_string())?;
    // assets.xml's meshdir is relative to the kitchen model: absolute files instead.
    // (The include already made them `A/<collision|visual>/<file>`.)
    for mesh in spec.mesh_iter_mut() {
        let file = PathBuf::from(mesh.file());
        let kind = file.parent().and_then(Path::file_name).unwrap_or_default();
        let name = file.file_name().unwrap_or_default();
        let absolute = assets.join("meshes").join(kind).join(name);
        mesh.set_file(&absolute.display().to_string());
    }
    for finger in ["panda0_leftfinger", "panda0_rightfinger"] {
        let body = spec
            .body_mut(finger)
            .ok_or_else(|| format!("no body {finger}"))?;
        // SAFETY: no handle to the finger or anything in it is kept.
        unsafe { body.delete() }.map_err(|e| e.to_string())?;
    }
    for (i, (mass, com, inertia)) in LINK_INERTIALS.iter().enumerate() {
        let name = format!("panda0_link{}", i + 1);
        let body = spec
            .body_mut(&name)
            .ok_or_else(|| format!("no body {name}"))?;
        set_inertial(body, *mass, *com, *inertia);
    }
    for (i, range) in JOINT_RANGES.iter().enumerate() {
        let name = format!("robot:panda0_joint{}", i + 1);
        let joint = spec
            .joint_mut(&name)
            .ok_or_else(|| format!("no joint {name}"))?;
        joint.damping_mut()[0] = JOINT_DAMPING;
        joint.set_armature(JOINT_ARMATURE);
        *joint.range_mut() = *range;
    }
    let link7 = spec
        .body_mut("panda0_link7")
        .ok_or_else(|| "no body panda0_link7".to_string())?;
    let hand = link7.add_body();
    hand.set_name("panda0_hand").map_err(|e| e.to_string())?;
    *hand.pos_mut() = [0.0, 0.0, 0.107];
    *hand.quat_mut() = [0.9238795, 0.0, 0.0, -0.3826834];
    hand.set_mass(0.73);
    *hand.ipos_mut() = [-0.01, 0.0, 0.03];
    *hand.inertia_mut() = [0.001, 0.0025, 0.0017];
    *hand.iquat_mut() = [1.0, 0.0, 0.0, 0.0];
    hand.set_explicitinertial(true);
    let site = link7.add_site();
    site.set_name("hand").map_err(|e| e.to_string())?;
    *site.pos_mut() = [0.0, 0.0, HAND_SITE_Z];
    // The wrist frame: link7's z (the approach) is the site's x; see the module doc.
    *site.quat_mut() = hand_site_quat(arm);
    *site.size_mut() = [0.01, 0.01, 0.01];
    Ok(spec)
}

/// The hand site's orientation in link7 (w, x, y, z) for arm `arm` (0 right, 1 left): the
/// hand's frame (a -45 degree turn about z, as the package's `end_effector` site), then a half
/// turn about y, so that at the identity the hand points down (its approach axis the site's
/// -z) with the fingers closing along y; the left hand's site is turned half a turn more
/// about that axis (the same shape: the gripper is symmetric), so that each arm reaches the
/// identity and a half turn about z (the clap's hands, which face each other) with its last
/// joint well inside its range, as mirror images of each other.
fn hand_site_quat(arm: usize) -> [f64; 4] {
    let h = std::f64::consts::FRAC_PI_8;
    let hand = [h.cos(), 0.0, 0.0, -h.sin()];
    let down = quat_mul(hand, [0.0, 0.0, 1.0, 0.0]);
    if arm == 0 {
        down
    } else {
        quat_mul(down, [0.0, 0.0, 0.0, 1.0])
    }
}

/// Hamilton product of (w, x, y, z) quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn set_inertial(body: &mut MjsBody, mass: f64, com: [f64; 3], inertia: [f64; 6]) {
    body.set_mass(mass);
    *body.ipos_mut() = com;
    *body.fullinertia_mut() = inertia;
    body.set_explicitinertial(true);
}

/// A compiled scene and the spec it came from (kept for `save_xml`).
pub struct Scene {
    pub spec: MjSpec,
    pub model: MjModel,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("nq", &self.model.ffi().nq)
            .field("nu", &self.model.ffi().nu)
            .finish()
    }
}

/// Each arm's base position (m, torso frame).
pub fn base_positions(offset: [f64; 3]) -> [[f64; 3]; 2] {
    let at = |y: f64| {
        [
            DEFAULT_BASE[0] + offset[0],
            y + offset[1],
            DEFAULT_BASE[2] + offset[2],
        ]
    };
    [at(-BASE_Y), at(BASE_Y)]
}

/// Builds and compiles the scene.
pub fn build(config: &SceneConfig) -> Result<Scene, SceneError> {
    let model_error = |message: String| SceneError::Model {
        dir: config.assets.clone(),
        message,
    };
    let mut spec = MjSpec::new();
    spec.option_mut().timestep = TIMESTEP;
    spec.option_mut().disableflags |= MjtDisableBit::mjDSBL_CONTACT as i32;
    let bases = base_positions(config.base_offset);
    for (arm, prefix) in PREFIXES.iter().enumerate() {
        // A body can be attached once: a fresh arm per attachment.
        let mut one = arm_spec(&config.assets, arm).map_err(model_error)?;
        if config.payload[arm] > 0.0 {
            let link7 = one.body_mut("panda0_link7").expect("built above");
            let payload = link7.add_body();
            payload
                .set_name("payload")
                .map_err(|e| model_error(e.to_string()))?;
            *payload.pos_mut() = [0.0, 0.0, HAND_SITE_Z];
            let m = config.payload[arm];
            // A small ball's inertia (2 cm radius): a point mass for the arm.
            let i = 0.4 * m * 0.02 * 0.02;
            payload.set_mass(m);
            *payload.inertia_mut() = [i, i, i];
            payload.set_explicitinertial(true);
        }
        let frame = spec.world_body_mut().add_frame();
        *frame.pos_mut() = bases[arm];
        let base = one.body_mut("base").expect("the wrapper's body");
        frame
            .attach_by_deep_copy(base, prefix, "")
            .map_err(|e| model_error(e.to_string()))?;
        for (j, limit) in TORQUE_LIMITS.iter().enumerate() {
            let motor = spec.add_actuator();
            motor
                .set_name(&format!("{prefix}motor{}", j + 1))
                .map_err(|e| model_error(e.to_string()))?;
            motor.set_target(&format!("{prefix}robot:panda0_joint{}", j + 1));
            motor.set_trntype(MjtTrn::mjTRN_JOINT);
            motor.set_to_motor();
            *motor.ctrlrange_mut() = [-limit, *limit];
            *motor.forcerange_mut() = [-limit, *limit];
            motor.set_ctrllimited(MjtLimited::mjLIMITED_TRUE);
            motor.set_forcelimited(MjtLimited::mjLIMITED_TRUE);
        }
    }
    let model = spec.compile().map_err(|e| model_error(e.to_string()))?;
    Ok(Scene { spec, model })
}

/// For tests: the assets as [`find_assets`] finds them, the workspace's .venv included
/// whatever the current directory.
pub fn test_assets() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    find_assets_with(None, &[Path::new("python3"), &venv]).unwrap_or_else(|e| panic!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    pub fn assets() -> PathBuf {
        crate::scene::test_assets()
    }

    #[test]
    fn a_relative_assets_directory_is_made_absolute_and_the_scene_builds_from_it() {
        let absolute = assets();
        let here = std::env::current_dir().unwrap();
        let relative = absolute
            .strip_prefix(&here)
            .map(Path::to_path_buf)
            .unwrap_or_else(|_| {
                // Up to the root, then down: relative whatever the current directory.
                let ups = here.components().count() - 1;
                let mut p = PathBuf::new();
                (0..ups).for_each(|_| p.push(".."));
                p.join(absolute.strip_prefix("/").unwrap())
            });
        assert!(relative.is_relative(), "{}", relative.display());
        let found = find_assets_with(Some(&relative), &[]).unwrap();
        assert_eq!(found, std::fs::canonicalize(&absolute).unwrap());
        build(&SceneConfig {
            assets: found,
            base_offset: [0.0; 3],
            payload: [0.0, 0.0],
        })
        .unwrap();
    }

    #[test]
    fn the_scene_has_two_seven_joint_arms_with_franka_masses_and_motors() {
        let scene = build(&SceneConfig {
            assets: assets(),
            base_offset: [0.0; 3],
            payload: [0.0, 0.0],
        })
        .unwrap();
        let m = scene.model.ffi();
        assert_eq!((m.nq, m.nv, m.nu), (14, 14, 14));
        assert_eq!(m.opt.timestep, TIMESTEP);
        for prefix in PREFIXES {
            let id = scene
                .model
                .name_to_id(MjtObjBase::mjOBJ_BODY, &format!("{prefix}panda0_link1"))
                .unwrap();
            // SAFETY: id < nbody.
            let mass = unsafe { *m.body_mass.add(id) };
            assert!((mass - 4.970684).abs() < 1e-9, "{prefix}: {mass}");
            assert!(scene
                .model
                .name_to_id(MjtObjBase::mjOBJ_SITE, &format!("{prefix}hand"))
                .is_some());
        }
        // SAFETY: nu entries of 2 each.
        let range = unsafe { std::slice::from_raw_parts(m.actuator_ctrlrange, 2 * 14) };
        assert_eq!(&range[6..12], &[-87.0, 87.0, -12.0, 12.0, -12.0, 12.0]);
    }

    #[test]
    fn a_payload_adds_its_mass_to_the_simulated_arm_only() {
        let with = |payload| {
            let scene = build(&SceneConfig {
                assets: assets(),
                base_offset: [0.0; 3],
                payload,
            })
            .unwrap();
            let m = scene.model.ffi();
            // SAFETY: nbody entries.
            let masses = unsafe { std::slice::from_raw_parts(m.body_mass, m.nbody as usize) };
            masses.iter().sum::<f64>()
        };
        let bare = with([0.0, 0.0]);
        assert!((with([0.5, 0.0]) - bare - 0.5).abs() < 1e-9);
    }
}
