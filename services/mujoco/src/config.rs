//! The flags: joint-sim's (`skillspring_joint_sim::config::Args`, flattened: the same names and
//! meanings; the few that do not apply to arms say so in --help) and the arms' own.

use std::path::PathBuf;

use clap::{Args as ClapArgs, CommandFactory, FromArgMatches, Parser};
use skillspring_joint_sim::config::{parse_vector, Args, ConfigError, Settings};

use crate::plant::{ArmsConfig, ArmsError};
use crate::scene::{find_assets, SceneConfig, SceneError};

#[derive(Parser, Debug)]
#[command(
    name = "skillspring-mujoco",
    version,
    about = "A joint-control process of skillspring on MuJoCo: two torque-controlled Franka Panda arms (effector 0 the right arm, 1 the left), with joint-sim's shared-memory contract, flags, pushes, poses and statistics.",
    after_help = "Each period (1 ms, one MuJoCo step): each arm's command acceleration becomes joint torques through the operational-space \
inertia of its hand's position, tau = Jp^T Lambda a + Coriolis, gravity and joint damping, and in that task's nullspace a rotational \
spring (critically damped at 10 rad/s through the wrist's inertia: 10-60 Nm/rad) turning the hand towards its wrist target, a pull away \
from joint limits (the elbow kept bent by 20 degrees or more) and a spring to the start posture; a joint faster than 0.7 of its \
velocity limit is damped on its own torque (counted as velocity_damped). Holds (the watchdog, COMMAND_HOLD, \
start-up, a diverged simulation) are gravity compensation with a critically damped joint spring at --hold-damping; teach mode \
(--teach) is gravity compensation and --teach-damping only, moved by pushes. Limits: Franka's torques (87/12 Nm), torque rate \
(1000 Nm/s), joint velocities and positions (braking before the stops), and joint-sim's Cartesian ones, by default Franka's \
(1.7 m/s, 13 m/s^2); each is counted \
(limited_torque, ...) and sets STATE_LIMITED. \
Wrists: at the identity orientation the hand points down with the fingers closing along y. Without --orientation (or --wrist) \
for an arm, the start's inverse kinematics chooses the hand's orientation and its wrist spring holds that one; with it, the \
start must reach it too. Pushes act on the hand at its fingertip centre. No contact is simulated: the hands pass through each \
other (min_hand_distance_m in the statistics). \
Flags of joint-sim that do not apply: --mass (the arms have their own inertia). --period-us must be 1000 (the timestep). \
The scene: gymnasium-robotics' Panda (pip install gymnasium-robotics), found by --franka-assets, SKILLSPRING_FRANKA_ASSETS, \
or the package python3 (then .venv/bin/python) imports; built twice, the controller's copy without --payload. Bases at \
y = -0.25 (right arm, effector 0) and +0.25 m (left arm, effector 1), x = -0.25, z = -0.4 m (in the tasks' torso frame: the \
shoulders level with it), facing +x; --base-offset moves both (the sweep's example: 0.4,0,-0.1). Statistics: joint-sim's, plus `arms` (per arm max_torque_ratio, max_torque_rate, min_joint_limit_margin_rad, the \
periods clamped by each limit) and min_hand_distance_m."
)]
pub struct MujocoArgs {
    #[command(flatten)]
    pub joint: Args,
    #[command(flatten)]
    pub arms: ArmArgs,
}

/// The arms' own flags.
#[derive(ClapArgs, Debug, Clone)]
pub struct ArmArgs {
    /// The gymnasium-robotics Panda model's directory
    /// (.../gymnasium_robotics/envs/assets/kitchen_franka/franka_assets).
    #[arg(long, value_name = "DIR")]
    pub franka_assets: Option<PathBuf>,
    /// A point mass (kg) at the hand(s) that the controller's model does not know.
    #[arg(long, default_value_t = 0.0, value_name = "KG")]
    pub payload: f64,
    /// Which hand carries --payload; default both.
    #[arg(long, value_name = "N")]
    pub payload_effector: Option<usize>,
    /// Moves both bases by X,Y,Z (m) from their default position.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vector, allow_hyphen_values = true, default_value = "0,0,0")]
    pub base_offset: [f64; 3],
    /// The hands' apparent mass to pushes (kg): the command's force also makes an external
    /// force, estimated from the joint torque residual, move the hand as it would this mass
    /// (joint-sim's point mass is 1 kg). Default off: the arm's own operational-space inertia.
    #[arg(long, value_name = "KG")]
    pub apparent_mass: Option<f64>,
    /// Record the joint positions at 50 Hz to FILE (JSON lines), and the scene as MJCF beside
    /// it (FILE.scene.xml), for rendering afterwards.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

/// Franka's Cartesian limits of the hand's translation (FCI's `p_dot_max`, `p_ddot_max`):
/// the defaults of --max-velocity (m/s) and --max-acceleration (m/s^2) on the arms. Beyond
/// them (joint-sim's 2 and 20) the tracking's fast switches drove joints into their velocity
/// and torque limits, which clip joints one by one and turn the hand off its path.
pub const FRANKA_MAX_VELOCITY: &str = "1.7";
pub const FRANKA_MAX_ACCELERATION: &str = "13";

/// The default start of a hand with no --start (m, torso frame): in front of its shoulder.
pub const DEFAULT_START: [[f64; 3]; 2] = [[0.35, -0.25, -0.1], [0.35, 0.25, -0.1]];

/// The command line: joint-sim's flags with this binary's defaults (two effectors).
pub fn command() -> clap::Command {
    MujocoArgs::command()
        .mut_arg("effectors", |a| {
            a.default_value("2")
                .help("Arms driven, 1 or 2 (effector 0 the right arm, 1 the left; with 1 the left arm is held)")
        })
        .mut_arg("start", |a| {
            a.help("A hand's start position X,Y,Z (m), reached by inverse kinematics before the loop starts; once per effector, in order. Default: right 0.35,-0.25,-0.1, left 0.35,0.25,-0.1")
        })
        .mut_arg("orientation", |a| {
            a.help("A hand's start orientation QX,QY,QZ,QW (a unit quaternion, world frame; the identity points the hand down), reached by inverse kinematics with --start and then the wrist spring's target; once per effector, in order. An arm without one (and without --wrist) keeps the orientation its start's inverse kinematics chose")
        })
        .mut_arg("mass", |a| a.help("Does not apply: the arms have their own inertia"))
        .mut_arg("max_acceleration", |a| {
            a.default_value(FRANKA_MAX_ACCELERATION)
                .help("Limit: the largest commanded acceleration of a hand (m/s^2, norm); default Franka's Cartesian limit. A command beyond it (or beyond the velocity or the workspace) is clamped, counted and flagged in the state (STATE_LIMITED)")
        })
        .mut_arg("max_velocity", |a| {
            a.default_value(FRANKA_MAX_VELOCITY)
                .help("Limit: the largest velocity a command may bring a hand to (m/s, norm); default Franka's Cartesian limit")
        })
}

/// Parses `argv`.
pub fn parse_from<I, T>(argv: I) -> Result<MujocoArgs, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let matches = command().try_get_matches_from(argv)?;
    MujocoArgs::from_arg_matches(&matches)
}

/// Why the arms cannot run: refused before any thread starts (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// Joint-sim's flags.
    #[error(transparent)]
    Settings(#[from] ConfigError),
    #[error("--payload must be a finite number of kg from 0 to 3, got {0}")]
    Payload(f64),
    #[error("--payload-effector must be 0 or 1, got {0}")]
    PayloadEffector(usize),
    #[error("--apparent-mass must be a finite number of kg from 0.1 to 100, got {0}")]
    ApparentMass(f64),
    /// The Panda model cannot be found.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// `--record`'s file (or the scene beside it) cannot be written.
    #[error("--record {}: {source}", path.display())]
    Record {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The scene did not build, the period is not its timestep, or a start is unreachable.
    #[error(transparent)]
    Plant(#[from] ArmsError),
}

/// Joint-sim's settings and the arms', checked. Finding the assets runs Python: done here,
/// once, before the loop.
pub fn settings(args: MujocoArgs) -> (Result<Settings, ConfigError>, ArmArgs, Given) {
    let given = Given {
        starts: args.joint.start.len(),
        orientations: if args.joint.wrist.is_some() {
            2
        } else {
            args.joint.orientation.len()
        },
    };
    (Settings::from_args(args.joint), args.arms, given)
}

/// How many effectors have a --start, and a wrist (--orientation, or any with --wrist).
#[derive(Debug, Clone, Copy)]
pub struct Given {
    pub starts: usize,
    pub orientations: usize,
}

/// The plant's configuration from the settings.
pub fn arms_config(s: &Settings, arms: &ArmArgs, given: Given) -> Result<ArmsConfig, StartError> {
    if !(0.0..=3.0).contains(&arms.payload) {
        return Err(StartError::Payload(arms.payload));
    }
    if let Some(m) = arms.apparent_mass.filter(|m| !(0.1..=100.0).contains(m)) {
        return Err(StartError::ApparentMass(m));
    }
    let payload = match arms.payload_effector {
        None => [arms.payload; 2],
        Some(e) if e < 2 => {
            let mut p = [0.0; 2];
            p[e] = arms.payload;
            p
        }
        Some(e) => return Err(StartError::PayloadEffector(e)),
    };
    let assets = find_assets(arms.franka_assets.as_deref())?;
    let mut start = DEFAULT_START;
    start[..given.starts].copy_from_slice(&s.start[..given.starts]);
    let orientation = [0, 1].map(|e| (e < given.orientations).then(|| s.wrists.at(e, 0.0, &mut 0)));
    Ok(ArmsConfig {
        scene: SceneConfig {
            assets,
            base_offset: arms.base_offset,
            payload,
        },
        start,
        orientation,
        teach: s.teach_damping.is_some(),
        hold_damping: s.hold_damping,
        apparent_mass: arms.apparent_mass,
        dt: s.period.as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_arms_by_default_and_the_joint_sim_flags_keep_their_names() {
        let args = parse_from(["skillspring-mujoco"]).unwrap();
        assert_eq!(args.joint.effectors, 2);
        assert_eq!(args.arms.payload, 0.0);
        // Franka's Cartesian limits, not joint-sim's 20 m/s^2 and 2 m/s.
        assert_eq!(args.joint.max_acceleration, 13.0);
        assert_eq!(args.joint.max_velocity, 1.7);
        let args = parse_from([
            "skillspring-mujoco",
            "--effectors",
            "1",
            "--start",
            "0.4,-0.2,0",
            "--payload",
            "0.5",
            "--payload-effector",
            "1",
            "--base-offset",
            "0.1,0,-0.05",
            "--robot",
            "arms",
        ])
        .unwrap();
        assert_eq!(args.joint.effectors, 1);
        assert_eq!(args.joint.start, [[0.4, -0.2, 0.0]]);
        assert_eq!(args.arms.payload_effector, Some(1));
        assert_eq!(args.arms.base_offset, [0.1, 0.0, -0.05]);
        assert!(parse_from(["x", "--base-offset", "1,2"]).is_err());
    }

    #[test]
    fn bad_payloads_are_refused_naming_the_flag() {
        let args = parse_from(["skillspring-mujoco", "--payload=-1"]).unwrap();
        let (s, arms, given) = settings(args);
        let e = arms_config(&s.unwrap(), &arms, given).unwrap_err();
        assert!(e.to_string().contains("--payload must be"), "{e}");
        let args = parse_from(["skillspring-mujoco", "--payload-effector", "2"]).unwrap();
        let (s, arms, given) = settings(args);
        let e = arms_config(&s.unwrap(), &arms, given).unwrap_err();
        assert!(e.to_string().contains("--payload-effector"), "{e}");
        let args = parse_from(["skillspring-mujoco", "--apparent-mass", "0"]).unwrap();
        let (s, arms, given) = settings(args);
        let e = arms_config(&s.unwrap(), &arms, given).unwrap_err();
        assert!(e.to_string().contains("--apparent-mass"), "{e}");
    }
}
