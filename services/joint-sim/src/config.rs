//! The joint simulator's settings: flags (`Args`), checked once into `Settings`, which the loop
//! can trust (a period the clock can keep, a stable hold and teach damping, effectors that
//! exist, a pose rate the publisher can keep).

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use skillspring_proto::keys::{check_name, BadName, Keys};
use skillspring_proto::link::Endpoints;
use skillspring_proto::shm::MAX_EFFECTORS;
use skillspring_service::rt::{RealTime, RealTimeArgs, RtError};
use skillspring_service::{Role, ZenohArgs};

use crate::limits::Limits;
use crate::push::{read_script, ScriptError, ScriptedPush};
use crate::wrist::{read_wrist_script, WristClock, Wrists};

#[derive(Parser, Debug)]
#[command(
    name = "skillspring-joint-sim",
    version,
    about = "The reference joint-control process of skillspring: owns the control clock (1 kHz by default), publishes the robot state over iceoryx2 every period, applies the reproducer's newest command to one simulated point mass per effector and holds the robot (decelerates it to rest) when commands stop.",
    after_help = "Shared memory: proto/src/shm.rs (services skillspring/<robot>/state, state-ready, and a command board per effector: command, command/1; \
each effector follows its own board's reproducer and is held without one). \
Wrists: the plant moves positions only; each effector's orientation is --orientation, turned by --wrist keyframes, and goes out in the state \
(a frame bound to the effector, effector:N, turns with it). \
Pushes over zenoh (a session is opened only with --connect, --listen or --zenoh-config): a query on <prefix>/joint/<robot>/push with a JSON payload \
{\"effector\": 0, \"force\": [fx, fy, fz], \"duration\": s}. \
Effector poses over zenoh (with a session, --pose-rate times a second): <prefix>/joint/<robot>/effector/<n>, a FramePose \
(A the wrist's rotation, b the position in m, captured_ns the UNIX time of the period it was measured in). \
Teach mode (--teach): kinesthetic teaching, as on a gravity-compensated arm moved by hand: commands are read, checked \
and counted but never applied (every state says STATE_HOLDING: the shared-memory contract has no bit of its own for \
teaching), and the effectors move only with pushes (--script, push queries), slowed by --teach-damping. \
Statistics: one JSON object on stdout at exit (and in --stats). Logs: RUST_LOG (default info), on stderr. \
Stops cleanly on SIGINT or SIGTERM."
)]
pub struct Args {
    /// Robot id: names the iceoryx2 services skillspring/<robot>/... and the zenoh push key.
    #[arg(long, default_value = "robot")]
    pub robot: String,
    /// Effectors (hands) to simulate, 1 or 2.
    #[arg(long, default_value_t = 1)]
    pub effectors: usize,
    /// Initial position X,Y,Z of an effector (m); give it once per effector, in order. Effectors
    /// without one start at the origin.
    #[arg(long = "start", value_name = "X,Y,Z", value_parser = parse_vector, allow_hyphen_values = true)]
    pub start: Vec<[f64; 3]>,
    /// Initial orientation QX,QY,QZ,QW of an effector's wrist (a unit quaternion, world
    /// frame); once per effector, in order. Effectors without one start at the identity.
    #[arg(long = "orientation", value_name = "QX,QY,QZ,QW", value_parser = parse_quaternion, allow_hyphen_values = true)]
    pub orientation: Vec<[f64; 4]>,
    /// Wrist turns: a JSON list of {"t": seconds since start, "effector": 0, "orientation":
    /// [qx, qy, qz, qw]} keyframes; each wrist turns from its --orientation at t = 0 through
    /// its keyframes (slerp) and stays at the last, until a command carries an orientation
    /// (COMMAND_ORIENTATION): from then on the skill turns that wrist.
    #[arg(long, value_name = "FILE")]
    pub wrist: Option<PathBuf>,
    /// What the --wrist keyframes' t counts from: `start`, the loop's first period; `drive`,
    /// the first period a command drives that effector (its skill's start, so that the wrist
    /// turns on the skill's clock: held at --orientation until then).
    #[arg(long, value_enum, default_value_t = WristClock::Start)]
    pub wrist_clock: WristClock,
    /// Control period in microseconds.
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Watchdog: hold once this many states in a row went unanswered.
    #[arg(long, default_value_t = 3)]
    pub watchdog: u64,
    /// Wake this many microseconds before each deadline and spin to it (less wake-up jitter,
    /// one core busy for that long each period); 0 sleeps to the deadline.
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// iceoryx2 global prefix (its resources' name prefix), so that parallel instances do not
    /// see each other; default iceoryx2's own (`iox2_`). The reproducer must use the same one.
    #[arg(long)]
    pub iox_prefix: Option<String>,
    /// Deceleration gain D (1/s) while holding: the effector follows a = -D v to rest.
    #[arg(long, default_value_t = 20.0)]
    pub hold_damping: f64,
    /// Mass of each effector (kg): a push of force F accelerates it by F / mass.
    #[arg(long, default_value_t = 1.0)]
    pub mass: f64,
    /// Limit: the largest commanded acceleration of an effector (m/s^2, the norm of its three
    /// axes). A command beyond it (or beyond the velocity or the workspace) is clamped,
    /// counted and flagged in the state (STATE_LIMITED).
    #[arg(long, default_value_t = 20.0)]
    pub max_acceleration: f64,
    /// Limit: the largest velocity a command may bring an effector to (m/s, norm).
    #[arg(long, default_value_t = 2.0)]
    pub max_velocity: f64,
    /// Limit: the workspace box's lower corner X,Y,Z (m); commands brake each effector to
    /// rest at its walls (at most max-acceleration) and never drive it out.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vector, allow_hyphen_values = true, default_value = "-2,-2,-2")]
    pub workspace_min: [f64; 3],
    /// Limit: the workspace box's upper corner X,Y,Z (m).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vector, allow_hyphen_values = true, default_value = "2,2,2")]
    pub workspace_max: [f64; 3],
    /// Limit: the largest commanded angular acceleration of a wrist (rad/s^2, norm; a command
    /// with an orientation), clamped, counted and flagged as the position's limits are.
    #[arg(long, default_value_t = 25.0)]
    pub max_angular_acceleration: f64,
    /// Limit: the largest angular velocity a command may bring a wrist to (rad/s, norm).
    #[arg(long, default_value_t = 2.5)]
    pub max_angular_velocity: f64,
    #[command(flatten)]
    pub real_time: RealTimeArgs,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Scripted pushes: a JSON list of {"t": seconds since start, "effector": 0,
    /// "force": [fx, fy, fz], "duration": seconds}, applied by the loop at those times (each a
    /// constant force; pushes that overlap add up). With --teach, a scripted demonstration.
    #[arg(long, value_name = "FILE")]
    pub script: Option<PathBuf>,
    /// Teach mode (kinesthetic teaching): the effectors are compliant and ignore commands (zero
    /// stiffness: no commanded acceleration; the commands are still read and counted, the
    /// watchdog runs, the states say STATE_HOLDING); they move only with pushes, under a light
    /// damping: a = force / mass - c v, c = --teach-damping.
    #[arg(long)]
    pub teach: bool,
    /// Teach mode's damping c (1/s): a hand let go at speed v coasts v / c and stops. Positive
    /// and at most 1/period (no overshoot), as --hold-damping.
    #[arg(long, default_value_t = 5.0)]
    pub teach_damping: f64,
    /// How many times a second (Hz, 0..=1000) each effector's pose is published over zenoh on
    /// <prefix>/joint/<robot>/effector/<n> (a FramePose, measured by the loop); 0 publishes
    /// none. Needs a zenoh session (--connect, --listen or --zenoh-config).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    pub pose_rate: f64,
    /// Also write the final statistics (JSON) to this file at exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// Stop by itself after this many seconds; default: run until SIGINT or SIGTERM.
    #[arg(long)]
    pub seconds: Option<f64>,
}

fn parse_quaternion(text: &str) -> Result<[f64; 4], String> {
    skillspring_proto::quat::unit_quaternion(parse_numbers(text, "QX,QY,QZ,QW (four numbers)")?)
}

/// A flag's `X,Y,Z`: three finite numbers (the arms' flags parse theirs here too).
pub fn parse_vector(text: &str) -> Result<[f64; 3], String> {
    parse_numbers(text, "X,Y,Z (three numbers)")
}

/// `N` comma-separated finite numbers; `form` says what was expected.
fn parse_numbers<const N: usize>(text: &str, form: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {form}, got `{text}`"));
    }
    let mut v = [0.0; N];
    for (slot, part) in v.iter_mut().zip(&parts) {
        *slot = part
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("`{part}` is not a finite number"))?;
    }
    Ok(v)
}

/// Settings checked by [`Settings::from_args`].
#[derive(Debug, Clone)]
pub struct Settings {
    /// Names the iceoryx2 services and the zenoh keys (a checked key chunk).
    pub robot: String,
    /// 1..=`MAX_EFFECTORS`.
    pub effectors: usize,
    /// Each effector's start (m); the ones without a `--start` at the origin.
    pub start: [[f64; 3]; MAX_EFFECTORS],
    /// Each effector's orientation over time (`--orientation`, `--wrist`).
    pub wrists: Wrists,
    /// The control period, 100 us to 1 s.
    pub period: Duration,
    /// Unanswered states in a row before holding, at least 1.
    pub watchdog: u64,
    /// How long before each deadline the loop spins, shorter than the period.
    pub spin: Duration,
    /// iceoryx2's prefix, usable in file names; `None`: iceoryx2's default.
    pub iox_prefix: Option<String>,
    /// Holding's deceleration gain D (1/s), at most 1/period.
    pub hold_damping: f64,
    /// Teach mode (`--teach`): the damping c (1/s) of the compliant effectors, which ignore
    /// commands; `None`: they follow commands.
    pub teach_damping: Option<f64>,
    /// Each point mass (kg), positive.
    pub mass: f64,
    /// The Cartesian limits commands are clamped to.
    pub limits: Limits,
    /// `--pose-rate` (Hz), and the period it gives; `None`: no poses (`--pose-rate 0`).
    pub pose_rate_hz: f64,
    pub pose_period: Option<Duration>,
    /// The loop thread's SCHED_FIFO, memory lock and CPU.
    pub real_time: RealTime,
    /// `None`: no zenoh session.
    pub endpoints: Option<Endpoints>,
    /// The zenoh keys under `--prefix`.
    pub keys: Keys,
    /// Scripted pushes, checked against the effectors.
    pub script: Vec<ScriptedPush>,
    /// `--stats`: where the statistics are also written at exit.
    pub stats: Option<PathBuf>,
    /// `--seconds`: the run's length; `None`: until a signal.
    pub seconds: Option<Duration>,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{0}")]
    Name(#[from] BadName),
    #[error("--effectors must be 1..={MAX_EFFECTORS}, got {0}")]
    Effectors(usize),
    #[error("--start was given {given} times for {effectors} effector(s)")]
    TooManyStarts { given: usize, effectors: usize },
    #[error("--orientation was given {given} times for {effectors} effector(s)")]
    TooManyOrientations { given: usize, effectors: usize },
    #[error("--period-us must be 100..=1000000, got {0}")]
    Period(u64),
    #[error("--watchdog must be at least 1 period, got 0")]
    Watchdog,
    #[error("--spin-us ({spin}) must be shorter than the period ({period})")]
    Spin { spin: u64, period: u64 },
    #[error(
        "--hold-damping must be positive and at most 1/period ({max} 1/s) so that holding \
         decelerates without overshoot, got {got}"
    )]
    HoldDamping { got: f64, max: f64 },
    #[error(
        "--teach-damping must be positive and at most 1/period ({max} 1/s) so that a hand let \
         go slows to rest without overshoot, got {got}"
    )]
    TeachDamping { got: f64, max: f64 },
    #[error(
        "--pose-rate must be a finite number of Hz from 0 (no poses) to {MAX_POSE_RATE_HZ}, \
         got {0}"
    )]
    PoseRate(f64),
    #[error("--mass must be a positive finite number of kg, got {0}")]
    Mass(f64),
    #[error("--max-acceleration must be a positive finite number of m/s^2, got {0}")]
    MaxAcceleration(f64),
    #[error("--max-velocity must be a positive finite number of m/s, got {0}")]
    MaxVelocity(f64),
    #[error("--max-angular-acceleration must be a positive finite number of rad/s^2, got {0}")]
    MaxAngularAcceleration(f64),
    #[error("--max-angular-velocity must be a positive finite number of rad/s, got {0}")]
    MaxAngularVelocity(f64),
    #[error("--workspace-min {min:?} must be below --workspace-max {max:?} on every axis")]
    Workspace { min: [f64; 3], max: [f64; 3] },
    #[error("{0}")]
    RealTime(#[from] RtError),
    #[error("--iox-prefix `{0}` is not usable as a file name prefix: use 1-32 characters from A-Z a-z 0-9 - _ .")]
    IoxPrefix(String),
    #[error("--seconds must be a positive number, got {0}")]
    Seconds(f64),
    #[error("{0}")]
    Script(#[from] ScriptError),
}

/// The fastest `--pose-rate` (Hz): the loop's own rate at the default period; the poses are
/// a monitoring and teaching stream, not the control path (that is iceoryx2's).
pub const MAX_POSE_RATE_HZ: f64 = 1000.0;

impl Settings {
    pub fn from_args(args: Args) -> Result<Settings, ConfigError> {
        check_name("robot", &args.robot)?;
        let keys = Keys::new(args.zenoh.prefix())?;
        let start = check_effectors(&args)?;
        if args.orientation.len() > args.effectors {
            return Err(ConfigError::TooManyOrientations {
                given: args.orientation.len(),
                effectors: args.effectors,
            });
        }
        let mut orientation = [[0.0, 0.0, 0.0, 1.0]; MAX_EFFECTORS];
        orientation[..args.orientation.len()].copy_from_slice(&args.orientation);
        let turns = match &args.wrist {
            Some(path) => read_wrist_script(path, args.effectors)?,
            None => Vec::new(),
        };
        check_clock(&args)?;
        let limits = check_plant(&args)?;
        let pose_period = check_pose_rate(args.pose_rate)?;
        let real_time = args.real_time.check()?;
        if let Some(p) = &args.iox_prefix {
            check_iox_prefix(p)?;
        }
        let seconds = match args.seconds {
            None => None,
            Some(s) if s > 0.0 && s.is_finite() => Some(Duration::from_secs_f64(s)),
            Some(s) => return Err(ConfigError::Seconds(s)),
        };
        let script = match &args.script {
            Some(path) => read_script(path, args.effectors)?,
            None => Vec::new(),
        };
        // No zenoh unless asked for: pushes by query are optional.
        let endpoints = args
            .zenoh
            .has_endpoints()
            .then(|| args.zenoh.endpoints(Role::Member));
        Ok(Settings {
            robot: args.robot,
            effectors: args.effectors,
            start,
            wrists: Wrists::new(orientation, turns, args.wrist_clock),
            period: Duration::from_micros(args.period_us),
            watchdog: args.watchdog,
            spin: Duration::from_micros(args.spin_us),
            iox_prefix: args.iox_prefix,
            hold_damping: args.hold_damping,
            teach_damping: args.teach.then_some(args.teach_damping),
            mass: args.mass,
            limits,
            pose_rate_hz: args.pose_rate,
            pose_period,
            real_time,
            endpoints,
            keys,
            script,
            stats: args.stats,
            seconds,
        })
    }
}

impl Settings {
    /// The damping (1/s) of an effector no command drives: `a = -D v` (plus its pushes). The
    /// hold's, or in teach mode the compliant hand's lighter one.
    pub fn rest_damping(&self) -> f64 {
        self.teach_damping.unwrap_or(self.hold_damping)
    }
}

/// The effector count, and the start positions (the rest at the origin).
fn check_effectors(args: &Args) -> Result<[[f64; 3]; MAX_EFFECTORS], ConfigError> {
    if args.effectors == 0 || args.effectors > MAX_EFFECTORS {
        return Err(ConfigError::Effectors(args.effectors));
    }
    if args.start.len() > args.effectors {
        return Err(ConfigError::TooManyStarts {
            given: args.start.len(),
            effectors: args.effectors,
        });
    }
    let mut start = [[0.0; 3]; MAX_EFFECTORS];
    start[..args.start.len()].copy_from_slice(&args.start);
    Ok(start)
}

/// A period the clock can keep, a watchdog, a spin shorter than the period.
fn check_clock(args: &Args) -> Result<(), ConfigError> {
    if !(100..=1_000_000).contains(&args.period_us) {
        return Err(ConfigError::Period(args.period_us));
    }
    if args.watchdog == 0 {
        return Err(ConfigError::Watchdog);
    }
    if args.spin_us >= args.period_us {
        return Err(ConfigError::Spin {
            spin: args.spin_us,
            period: args.period_us,
        });
    }
    Ok(())
}

/// A stable hold and teach damping, a mass, and the limits the loop enforces.
fn check_plant(args: &Args) -> Result<Limits, ConfigError> {
    let dt = args.period_us as f64 * 1e-6;
    // Semi-implicit Euler of dv = -D v dt keeps v's sign while D dt <= 1.
    let damps = |d: f64| d > 0.0 && d * dt <= 1.0;
    if !damps(args.hold_damping) {
        return Err(ConfigError::HoldDamping {
            got: args.hold_damping,
            max: 1.0 / dt,
        });
    }
    // Checked without --teach too: a bad value is a typo either way.
    if !damps(args.teach_damping) {
        return Err(ConfigError::TeachDamping {
            got: args.teach_damping,
            max: 1.0 / dt,
        });
    }
    if !(args.mass > 0.0 && args.mass.is_finite()) {
        return Err(ConfigError::Mass(args.mass));
    }
    let positive = |x: f64| x > 0.0 && x.is_finite();
    if !positive(args.max_acceleration) {
        return Err(ConfigError::MaxAcceleration(args.max_acceleration));
    }
    if !positive(args.max_velocity) {
        return Err(ConfigError::MaxVelocity(args.max_velocity));
    }
    if !positive(args.max_angular_acceleration) {
        return Err(ConfigError::MaxAngularAcceleration(
            args.max_angular_acceleration,
        ));
    }
    if !positive(args.max_angular_velocity) {
        return Err(ConfigError::MaxAngularVelocity(args.max_angular_velocity));
    }
    if (0..3).any(|r| args.workspace_min[r] >= args.workspace_max[r]) {
        return Err(ConfigError::Workspace {
            min: args.workspace_min,
            max: args.workspace_max,
        });
    }
    Ok(Limits {
        max_acceleration: args.max_acceleration,
        max_velocity: args.max_velocity,
        workspace_min: args.workspace_min,
        workspace_max: args.workspace_max,
        max_angular_acceleration: args.max_angular_acceleration,
        max_angular_velocity: args.max_angular_velocity,
    })
}

/// The pose publisher's period, `None` for a rate of 0.
fn check_pose_rate(hz: f64) -> Result<Option<Duration>, ConfigError> {
    if !(0.0..=MAX_POSE_RATE_HZ).contains(&hz) {
        // NaN too: it is in no range.
        return Err(ConfigError::PoseRate(hz));
    }
    Ok((hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz)))
}

/// An iceoryx2 prefix is part of file names.
fn check_iox_prefix(p: &str) -> Result<(), ConfigError> {
    let ok = !p.is_empty()
        && p.len() <= 32
        && p.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(ConfigError::IoxPrefix(p.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> Args {
        let mut argv = vec!["skillspring-joint-sim"];
        argv.extend_from_slice(extra);
        Args::try_parse_from(argv).expect("flags parse")
    }

    #[test]
    fn defaults_are_one_effector_at_the_origin_at_1_khz() {
        let s = Settings::from_args(args(&[])).unwrap();
        assert_eq!(s.robot, "robot");
        assert_eq!(s.effectors, 1);
        assert_eq!(s.period, Duration::from_millis(1));
        assert_eq!(s.watchdog, 3);
        assert_eq!(s.hold_damping, 20.0);
        // A small arm's limits.
        assert_eq!(
            s.limits,
            Limits {
                max_acceleration: 20.0,
                max_velocity: 2.0,
                workspace_min: [-2.0; 3],
                workspace_max: [2.0; 3],
                // Franka's Cartesian rotation limits.
                max_angular_acceleration: 25.0,
                max_angular_velocity: 2.5,
            }
        );
        assert_eq!(s.start, [[0.0; 3]; MAX_EFFECTORS]);
        // Commands are followed; poses at 100 Hz (once there is a session).
        assert_eq!(s.teach_damping, None);
        assert_eq!(s.rest_damping(), 20.0);
        assert_eq!(s.pose_period, Some(Duration::from_millis(10)));
        assert!(s.endpoints.is_none());
        assert_eq!(s.keys.prefix(), "skill");
    }

    #[test]
    fn a_session_that_only_connects_also_listens_on_loopback() {
        let s = Settings::from_args(args(&["--connect", "tcp/127.0.0.1:7447"])).unwrap();
        let e = s.endpoints.unwrap();
        assert_eq!(e.connect, ["tcp/127.0.0.1:7447"]);
        assert_eq!(
            e.listen,
            [skillspring_proto::keys::DEFAULT_LISTEN_EPHEMERAL]
        );
        let s = Settings::from_args(args(&["--listen", "tcp/127.0.0.1:7500"])).unwrap();
        assert_eq!(s.endpoints.unwrap().listen, ["tcp/127.0.0.1:7500"]);
    }

    #[test]
    fn start_positions_are_given_per_effector() {
        let s = Settings::from_args(args(&[
            "--effectors",
            "2",
            "--start",
            "0.1,0.2,0.3",
            "--start",
            "-1,0,2.5",
        ]))
        .unwrap();
        assert_eq!(s.start, [[0.1, 0.2, 0.3], [-1.0, 0.0, 2.5]]);
        assert!(Settings::from_args(args(&["--start", "0,0,0", "--start", "1,1,1"])).is_err());
        assert!(Args::try_parse_from(["x", "--start", "1,2"]).is_err());
        assert!(Args::try_parse_from(["x", "--start", "1,2,nan"]).is_err());
    }

    #[test]
    fn teach_mode_rests_under_its_own_damping_and_a_pose_rate_of_0_publishes_none() {
        let s = Settings::from_args(args(&["--teach"])).unwrap();
        assert_eq!(s.teach_damping, Some(5.0));
        assert_eq!(s.rest_damping(), 5.0);
        let s = Settings::from_args(args(&["--teach", "--teach-damping", "12.5"])).unwrap();
        assert_eq!(s.rest_damping(), 12.5);
        // Without --teach the value is checked but not used.
        let s = Settings::from_args(args(&["--teach-damping", "12.5"])).unwrap();
        assert_eq!((s.teach_damping, s.rest_damping()), (None, 20.0));
        let s = Settings::from_args(args(&["--pose-rate", "0"])).unwrap();
        assert_eq!(s.pose_period, None);
        let s = Settings::from_args(args(&["--pose-rate", "1000"])).unwrap();
        assert_eq!(s.pose_period, Some(Duration::from_millis(1)));
        let s = Settings::from_args(args(&["--pose-rate", "0.5"])).unwrap();
        assert_eq!(s.pose_period, Some(Duration::from_secs(2)));
    }

    #[test]
    fn bad_teach_damping_and_pose_rates_say_which_flag_and_why() {
        for (bad, message) in [
            (
                &["--teach-damping", "0"][..],
                "--teach-damping must be positive",
            ),
            // c dt = 2 at 1 kHz: the hand would overshoot rest and oscillate.
            (&["--teach-damping", "2000"], "at most 1/period (1000 1/s)"),
            (&["--teach", "--teach-damping=-1"], "got -1"),
            (&["--teach-damping", "inf"], "got inf"),
            (
                &["--pose-rate=-1"],
                "--pose-rate must be a finite number of Hz",
            ),
            (&["--pose-rate", "1000.5"], "to 1000, got 1000.5"),
            (&["--pose-rate", "NaN"], "got NaN"),
            (&["--pose-rate", "inf"], "got inf"),
        ] {
            let e = Settings::from_args(args(bad)).unwrap_err().to_string();
            assert!(e.contains(message), "{bad:?}: {e}");
        }
    }

    #[test]
    fn settings_the_loop_cannot_keep_are_refused() {
        for bad in [
            &["--effectors", "3"][..],
            &["--period-us", "10"],
            &["--watchdog", "0"],
            &["--spin-us", "1000"],
            &["--hold-damping", "0"],
            // D dt = 2: the hold would overshoot and oscillate.
            &["--hold-damping", "2000"],
            &["--mass=-1"],
            &["--robot", "a/b"],
            &["--iox-prefix", "a/b"],
            &["--seconds", "0"],
            &["--rt-priority", "100"],
            // No host has this many CPUs (CPU_SETSIZE is 1024).
            &["--cpu", "4096"],
            &["--max-acceleration", "0"],
            &["--max-velocity=-1"],
            &["--max-angular-acceleration", "0"],
            &["--max-angular-velocity=nan"],
            &["--workspace-min", "0,0,0", "--workspace-max", "1,0,1"],
        ] {
            assert!(Settings::from_args(args(bad)).is_err(), "{bad:?}");
        }
    }

    /// The value of `NAME="..."` in the robot host's example flags file, split as systemd splits
    /// an unbraced `$NAME` in ExecStart=.
    fn robot_host_flags(name: &str) -> Vec<String> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/hosts/robot-host.env"
        );
        let text = std::fs::read_to_string(path).unwrap();
        let start = format!("{name}=\"");
        let line = text
            .lines()
            .find_map(|l| l.strip_prefix(&start))
            .unwrap_or_else(|| panic!("{name} is not in {path}"));
        let value = line.strip_suffix('"').expect("a closing quote");
        value.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn the_robot_host_example_flags_parse_and_its_unit_passes_them() {
        let flags = robot_host_flags("JOINT_SIM_ARGS");
        let mut argv = vec!["skillspring-joint-sim", "--robot", "arm1"];
        argv.extend(flags.iter().map(String::as_str));
        let mut args = Args::try_parse_from(argv).expect("the example's flags parse");
        assert_eq!(args.real_time.rt_priority, 80);
        assert_eq!(args.real_time.cpu, Some(1));
        assert_eq!(
            args.zenoh.zenoh_config.as_deref(),
            Some(std::path::Path::new("/etc/skillspring/robot-arm1.json5"))
        );
        // CPU 1 may not exist where the tests run; the rest must be valid anywhere.
        args.real_time.cpu = None;
        let s = Settings::from_args(args).unwrap();
        assert_eq!(s.real_time.priority(), 80);
        assert!(s.endpoints.is_some(), "a session: pushes by query");
        let unit = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/systemd/skillspring-joint-sim@.service"
        ))
        .unwrap();
        for line in [
            "EnvironmentFile=/etc/skillspring/robot-%i.env",
            "ExecStart=/usr/local/bin/skillspring-joint-sim --robot %i $JOINT_SIM_ARGS",
            "LimitRTPRIO=99",
            "LimitMEMLOCK=infinity",
            "PrivateTmp=no",
        ] {
            assert!(unit.lines().any(|l| l == line), "missing {line}");
        }
    }
}
