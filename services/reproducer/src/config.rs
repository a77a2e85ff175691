//! The reproducer's flags and bindings file, validated once into a [`Config`]: everything the
//! rest of the process reads is checked here.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::core::CoreConfig;
use crate::guard::{model_limit, Limit, DEFAULT_MAX_MODEL_BYTES};
use crate::prepare::Binding;
use clap::Parser;
use skillspring_ingest::sources::PoseSource;
use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::lifecycle::OnStale;
use skillspring_proto::link::Endpoints;
use skillspring_proto::quat::rotation_matrix;
use skillspring_proto::shm::MAX_EFFECTORS;
use skillspring_service::rt::{RealTime, RealTimeArgs};
use skillspring_service::{Role, ZenohArgs};

#[derive(Parser, Debug)]
#[command(
    name = "skillspring-reproducer",
    version,
    about = "The skillspring reproducer: follows a skill's model and frames over zenoh and turns every robot state from the joint-control process into a command (iceoryx2, 1 kHz).",
    after_help = "States (status and telemetry carry them): Idle (no model), Ready (a model, no Start), WaitingForFrames (started, a streamed frame has no fresh pose yet), Running, HoldingStale (a streamed frame went stale: hold, resume from there when fresh), Stopped (an operator's Stop or Reset: only a Start leaves it), Done (the motion's end: the final attractor). Every state but Running and Done sends COMMAND_HOLD.\nFrame bindings (--frame NAME=SOURCE, or per skill in --bindings FILE): stream (the default: poses on <prefix>/frames/<skill>/<NAME>), stream:NAME (a named pose stream, <prefix>/poses/NAME, that serves every skill), ros2:/TOPIC[#CHILD] (a ROS 2 PoseStamped, TransformStamped or TFMessage topic over rmw_zenoh in --ros-domain; CHILD picks a TFMessage's transform; the header stamp is the capture time), robot:ROBOT/N (effector N of a robot as its joint side publishes it), effector:N (this robot's effector N, from the loop's own state), fixed:X,Y,Z[,QX,QY,QZ,QW]; poses of other frame names, and poses on the frame key of a frame bound to a source, are dropped. A pose's age is judged on its capture time.\nA model is accepted only if it matches the binding: the followed skill (key and message), the D and input kind of the first accepted model, frame names that are bound (a binding, or a frame of the first accepted model) and kp <= --max-kp; a refused model is logged and counted, and the running one runs on. The latest model is asked for every 0.5 s until one is accepted, then every 2 s; a publication is followed only when newer, the trainer's answers also when lower (after two in a row, or at once after a SelectSkill, a Reset or a trainer that appears: WIRE.md, Model versions). SelectSkill holds, drops the old skill's model and starts the new one with a Start (or --autostart).\nControl (every reproducer of a robot answers on its control key; a request naming another effector is not answered): a Start is refused while there is no model (Idle: it is not kept for later); a Start after Done replays the motion from its beginning. Each control request is logged with the requester's session id (the sender's word), each lifecycle transition once with its cause. Each reproducer declares the token alive/reproducer/<robot>/<effector>.\nInputs over their size limit (a frame pose 1 KiB, a control query 4 KiB, a model --max-model-bytes) are dropped unread; drops are counted and logged at most once a second per reason, and summed up at exit.\nReal time (--rt-priority, --cpu) applies to the loop thread when it starts, before its first state; deploy/systemd/skillspring-reproducer@.service grants what it needs.\nKeys and messages: proto/WIRE.md. Logs: RUST_LOG. Stops on SIGINT/SIGTERM and prints its loop statistics as JSON."
)]
pub struct Args {
    /// Robot id: names the iceoryx2 services and the control and telemetry keys.
    #[arg(long, default_value = "robot")]
    robot: String,
    /// The skill to follow first (its latest model, then every new version); SelectSkill
    /// switches.
    #[arg(long)]
    skill: String,
    /// The effector this skill drives (0 or 1), through that effector's command board; a
    /// second arm is a second reproducer with the other index (the joint side holds an
    /// effector no reproducer drives).
    #[arg(long, default_value_t = 0)]
    effector: usize,
    /// Where each of --skill's frames comes from (repeatable), e.g. `goal=stream`,
    /// `goal=stream:box`, `goal=ros2:/mocap/box`, `other=robot:arm2/0`, `other=effector:1`,
    /// `torso=fixed:0,0,0.4`.
    #[arg(long = "frame")]
    frames: Vec<String>,
    /// The ROS 2 domain of `ros2:` sources (rmw_zenoh's key starts with it).
    #[arg(long, default_value_t = 0)]
    ros_domain: u32,
    /// For task-variable models of --skill: the frame whose position is the input.
    #[arg(long)]
    input_frame: Option<String>,
    /// Frame bindings per skill, a TOML file (`[skills.NAME] frames = { goal = "stream" }`,
    /// `input_frame = "goal"`; see deploy/bindings.toml), for the skills SelectSkill may switch
    /// to; a skill in neither streams all its frames.
    #[arg(long)]
    bindings: Option<PathBuf>,
    /// Start the skill when its first model is accepted (otherwise wait for a Start control);
    /// never after an operator's Stop, which only a Start leaves.
    #[arg(long)]
    autostart: bool,
    /// Variable stiffness in [KP_MIN, KP_MAX] instead of the model's constant gains.
    #[arg(long, num_args = 2, value_names = ["KP_MIN", "KP_MAX"])]
    variable_stiffness: Option<Vec<f64>>,
    /// Largest stiffness kp (1/s^2) run: a model with a larger kp is refused, and
    /// --variable-stiffness's KP_MAX must not be above it.
    #[arg(long, default_value_t = 1000.0)]
    max_kp: f64,
    /// A streamed frame whose latest pose was captured longer ago than this is stale (ms).
    #[arg(long, default_value_t = 200.0)]
    max_frame_age_ms: f64,
    /// Tolerated offset between a pose publisher's clock and this host's (ms): a capture time
    /// up to this far in the future counts as now, a later one is refused.
    #[arg(long, default_value_t = 50.0)]
    clock_tolerance_ms: f64,
    /// What a stale frame does while running: hold (HoldingStale, resume when fresh) or
    /// continue (run on its last pose, flagged).
    #[arg(long, default_value = "hold")]
    on_stale: OnStale,
    /// Telemetry rate (Hz), downsampled from the loop; the frame relevance is computed on
    /// these ticks only (the command does not need it).
    #[arg(long, default_value_t = 100.0)]
    telemetry_hz: f64,
    /// The joint side's period (us): each command's input is this far ahead of its state (times
    /// the time scale), and later commands count as late. 100..=1000000, as the joint side's.
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// Poll for states instead of sleeping on the iceoryx2 event (burns a core).
    #[arg(long)]
    spin: bool,
    /// iceoryx2 global prefix (tests isolate themselves with it).
    #[arg(long)]
    iox_prefix: Option<String>,
    #[command(flatten)]
    real_time: RealTimeArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Write the final loop statistics (JSON) here at exit.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Largest model (bytes) decoded from a publication or a reply; a larger one is dropped
    /// unread.
    #[arg(long, default_value_t = DEFAULT_MAX_MODEL_BYTES)]
    max_model_bytes: usize,
}

/// How one skill's frames are bound.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkillBinding {
    pub frames: HashMap<String, Binding>,
    /// For task-variable models: the frame whose position is the input.
    pub input_frame: Option<String>,
}

/// The validated configuration.
pub struct Config {
    pub robot: String,
    /// The skill followed at start.
    pub skill: String,
    /// Per skill; a skill not named streams all its frames.
    pub skills: HashMap<String, SkillBinding>,
    /// The ROS 2 domain of `ros2:` sources.
    pub ros_domain: u32,
    pub autostart: bool,
    pub stiffness: Option<(f64, f64)>,
    pub max_kp: f64,
    pub clock_tolerance_ns: u64,
    pub keys: Keys,
    pub endpoints: Endpoints,
    pub stats: Option<PathBuf>,
    pub model_limit: Limit,
    pub iox_prefix: Option<String>,
    pub spin: bool,
    /// The loop thread's SCHED_FIFO, memory lock and CPU.
    pub real_time: RealTime,
    pub core: CoreConfig,
}

impl Config {
    /// Every source bound in any skill's binding, once each, with its key expression: what the
    /// reproducer subscribes to at start, so that a SelectSkill needs no new subscription.
    pub fn sources(&self) -> Result<Vec<(PoseSource, String)>, String> {
        let mut out: Vec<(PoseSource, String)> = Vec::new();
        for binding in self.skills.values() {
            for b in binding.frames.values() {
                let Binding::Source(source) = b else { continue };
                if out.iter().any(|(s, _)| s == source) {
                    continue;
                }
                if let Some(key) = source
                    .key(&self.keys, self.ros_domain)
                    .map_err(|e| e.to_string())?
                {
                    out.push((source.clone(), key));
                }
            }
        }
        Ok(out)
    }

    /// The binding of `skill` (the default, all streamed, for a skill not configured).
    pub fn binding(&self, skill: &str) -> SkillBinding {
        self.skills.get(skill).cloned().unwrap_or_default()
    }
}

/// One `NAME=SOURCE` binding; `what` names where it came from in errors.
pub fn parse_binding(what: &str, name: &str, source: &str) -> Result<Binding, String> {
    let bad = |why: &str| format!("{what} {name}={source}: {why}");
    if source == "stream" {
        return Ok(Binding::Stream);
    }
    if let Some(e) = source.strip_prefix("effector:") {
        let e: usize = e.parse().map_err(|_| bad("effector:N takes an index"))?;
        if e >= MAX_EFFECTORS {
            return Err(bad(&format!("a robot has effectors 0..{MAX_EFFECTORS}")));
        }
        return Ok(Binding::Effector(e));
    }
    // Every other source has the syntax of `skillspring_ingest::sources`, shared with the recorder.
    match source.parse::<PoseSource>() {
        Ok(PoseSource::Fixed(pose)) => Ok(Binding::Fixed {
            a: rotation_matrix(pose.orientation),
            b: pose.position,
        }),
        Ok(source) => Ok(Binding::Source(source)),
        Err(e) => Err(bad(&format!(
            "{e}; or stream (the skill's own frame key) or effector:N (this robot's effector)"
        ))),
    }
}

/// The `--bindings` file.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BindingsFile {
    skills: HashMap<String, SkillEntry>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SkillEntry {
    #[serde(default)]
    frames: HashMap<String, String>,
    input_frame: Option<String>,
}

/// Reads a bindings file: skill name to its frames' sources.
pub fn read_bindings(path: &Path) -> Result<HashMap<String, SkillBinding>, String> {
    let at = |e: &dyn std::fmt::Display| format!("--bindings {}: {e}", path.display());
    let text = std::fs::read_to_string(path).map_err(|e| at(&e))?;
    let file: BindingsFile = toml::from_str(&text).map_err(|e| at(&e))?;
    let mut skills = HashMap::new();
    for (skill, entry) in file.skills {
        check_name("skill", &skill).map_err(|e| at(&e))?;
        let what = format!("--bindings {} [skills.{skill}]", path.display());
        let frames = entry
            .frames
            .iter()
            .map(|(name, source)| Ok((name.clone(), parse_binding(&what, name, source)?)))
            .collect::<Result<_, String>>()?;
        skills.insert(
            skill,
            SkillBinding {
                frames,
                input_frame: entry.input_frame,
            },
        );
    }
    Ok(skills)
}

impl Args {
    /// The bindings of every skill: the file's, and `--skill`'s from the flags.
    fn skills(&self) -> Result<HashMap<String, SkillBinding>, String> {
        let mut skills = match &self.bindings {
            Some(path) => read_bindings(path)?,
            None => HashMap::new(),
        };
        if self.frames.is_empty() && self.input_frame.is_none() {
            return Ok(skills);
        }
        if skills.contains_key(&self.skill) {
            return Err(format!(
                "the frames of `{}` are given both by --frame/--input-frame and in --bindings: give them in one place",
                self.skill
            ));
        }
        let frames = self
            .frames
            .iter()
            .map(|s| {
                let (name, source) = s
                    .split_once('=')
                    .ok_or_else(|| format!("--frame {s}: expected NAME=SOURCE"))?;
                Ok((name.to_string(), parse_binding("--frame", name, source)?))
            })
            .collect::<Result<_, String>>()?;
        let input_frame = self.input_frame.clone();
        skills.insert(
            self.skill.clone(),
            SkillBinding {
                frames,
                input_frame,
            },
        );
        Ok(skills)
    }

    /// Checks every flag and reads the bindings file.
    pub fn config(self) -> Result<Config, String> {
        check_name("robot", &self.robot).map_err(|e| e.to_string())?;
        check_name("skill", &self.skill).map_err(|e| e.to_string())?;
        let keys = Keys::new(self.zenoh.prefix()).map_err(|e| e.to_string())?;
        let skills = self.skills()?;
        if self.effector >= MAX_EFFECTORS {
            return Err(format!(
                "--effector must be below {MAX_EFFECTORS}, got {}",
                self.effector
            ));
        }
        if self.max_model_bytes == 0 {
            return Err("--max-model-bytes must be at least 1".into());
        }
        if !(100..=1_000_000).contains(&self.period_us) {
            return Err(format!(
                "--period-us must be 100..=1000000 (the joint side's period), got {}",
                self.period_us
            ));
        }
        if !(self.max_kp.is_finite() && self.max_kp > 0.0) {
            return Err(format!("--max-kp must be positive, got {}", self.max_kp));
        }
        let stiffness = match self.variable_stiffness.as_deref() {
            Some([lo, hi]) if *lo > 0.0 && lo <= hi && *hi <= self.max_kp => Some((*lo, *hi)),
            Some(_) => {
                return Err(format!(
                    "--variable-stiffness needs 0 < KP_MIN <= KP_MAX <= --max-kp ({})",
                    self.max_kp
                ))
            }
            None => None,
        };
        let ms = |what: &str, v: f64| {
            if v.is_finite() && (0.0..=3.6e6).contains(&v) {
                Ok((v * 1e6) as u64)
            } else {
                Err(format!("{what} must be 0..=3600000 ms, got {v}"))
            }
        };
        let max_frame_age_ns = ms("--max-frame-age-ms", self.max_frame_age_ms)?;
        let clock_tolerance_ns = ms("--clock-tolerance-ms", self.clock_tolerance_ms)?;
        if !(self.telemetry_hz.is_finite() && self.telemetry_hz > 0.0) {
            return Err(format!(
                "--telemetry-hz must be positive, got {}",
                self.telemetry_hz
            ));
        }
        let telemetry_every = (1000.0 / self.telemetry_hz.clamp(0.1, 1000.0))
            .round()
            .max(1.0) as u64;
        let real_time = self.real_time.check().map_err(|e| e.to_string())?;
        let endpoints = self.zenoh.endpoints(Role::Member);
        Ok(Config {
            robot: self.robot,
            skill: self.skill,
            skills,
            ros_domain: self.ros_domain,
            autostart: self.autostart,
            stiffness,
            max_kp: self.max_kp,
            clock_tolerance_ns,
            keys,
            endpoints,
            stats: self.stats,
            model_limit: model_limit(self.max_model_bytes),
            iox_prefix: self.iox_prefix,
            spin: self.spin,
            real_time,
            core: CoreConfig {
                effector: self.effector,
                period_ns: self.period_us * 1000,
                max_frame_age_ns,
                on_stale: self.on_stale,
                telemetry_every,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(args: &[&str]) -> Result<Config, String> {
        let mut all = vec!["skillspring-reproducer", "--skill", "reach"];
        all.extend_from_slice(args);
        Args::try_parse_from(all)
            .map_err(|e| e.to_string())?
            .config()
    }

    #[test]
    fn flags_bind_the_first_skill_and_bad_values_are_refused_with_the_flag() {
        let c = config(&[
            "--frame",
            "goal=stream",
            "--frame",
            "torso=fixed:0,0,0.4",
            "--frame",
            "box=stream:box",
            "--frame",
            "tool=ros2:/mocap/tool",
            "--frame",
            "table=fixed:1,0,0,0,0,1,0",
            "--ros-domain",
            "3",
        ])
        .unwrap();
        let reach = c.binding("reach");
        assert_eq!(reach.frames["goal"], Binding::Stream);
        assert_eq!(
            reach.frames["torso"],
            Binding::Fixed {
                a: crate::prepare::identity(),
                b: [0.0, 0.0, 0.4]
            }
        );
        // Half a turn about z.
        assert_eq!(
            reach.frames["table"],
            Binding::Fixed {
                a: [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0],
                b: [1.0, 0.0, 0.0]
            }
        );
        assert_eq!(
            reach.frames["box"],
            Binding::Source(PoseSource::Stream("box".into()))
        );
        let mut keys: Vec<String> = c.sources().unwrap().into_iter().map(|(_, k)| k).collect();
        keys.sort();
        assert_eq!(keys, ["3/mocap/tool/*/*", "skill/poses/box"]);
        assert_eq!(c.binding("other"), SkillBinding::default());
        assert_eq!(c.core.on_stale, OnStale::Hold);
        assert_eq!(c.core.max_frame_age_ns, 200_000_000);
        for (args, words) in [
            (&["--frame", "goal"][..], "expected NAME=SOURCE"),
            (&["--frame", "goal=effector:2"], "effectors 0..2"),
            (&["--frame", "goal=fixed:1,2,3,4"], "X,Y,Z,QX,QY,QZ,QW"),
            (&["--frame", "goal=camera"], "stream:NAME, ros2:/TOPIC"),
            (&["--frame", "goal=ros2:mocap"], "ros2:/TOPIC"),
            (&["--effector", "2"], "--effector must be below 2"),
            (
                &["--variable-stiffness", "10", "5000"],
                "<= --max-kp (1000)",
            ),
            (&["--max-kp", "0"], "--max-kp must be positive"),
            (&["--max-frame-age-ms=-1"], "--max-frame-age-ms must be"),
            (&["--on-stale", "pause"], "hold or continue"),
            (&["--period-us", "50"], "--period-us must be"),
            (
                &["--rt-priority", "100"],
                "--rt-priority must be 0 (off) or 1..=99",
            ),
            (&["--cpu", "4096"], "--cpu 4096: this host has CPUs"),
        ] {
            let e = config(args)
                .err()
                .unwrap_or_else(|| panic!("{args:?} accepted"));
            assert!(e.contains(words), "{args:?}: {e}");
        }
    }

    #[test]
    fn a_bindings_file_binds_several_skills() {
        let path = skillspring_test_support::temp_file(
            "repro-bindings",
            "bindings.toml",
            "[skills.reach]\nframes = { goal = \"stream\", torso = \"fixed:0,0,0.4\" }\n\
             [skills.track]\nframes = { box = \"stream\", other = \"effector:1\" }\ninput_frame = \"box\"\n",
        );
        let p = path.to_str().unwrap();
        let c = config(&["--bindings", p]).unwrap();
        assert_eq!(c.binding("reach").frames.len(), 2);
        let track = c.binding("track");
        assert_eq!(track.frames["other"], Binding::Effector(1));
        assert_eq!(track.input_frame.as_deref(), Some("box"));
        // The same skill in the file and in flags is ambiguous.
        let e = config(&["--bindings", p, "--frame", "goal=stream"])
            .err()
            .unwrap();
        assert!(e.contains("in one place"), "{e}");
        std::fs::write(&path, "[skills.reach]\nframes = { goal = \"camera\" }\n").unwrap();
        let e = config(&["--bindings", p]).err().unwrap();
        assert!(e.contains("[skills.reach] goal=camera"), "{e}");
        std::fs::write(&path, "[skills.reach]\nframe = {}\n").unwrap();
        let e = config(&["--bindings", p]).err().unwrap();
        assert!(e.contains("unknown field"), "{e}");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn the_example_bindings_file_reads() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/bindings.toml"
        ));
        let skills = read_bindings(path).unwrap();
        assert_eq!(skills["reach"].frames["goal"], Binding::Stream);
        assert_eq!(skills["track"].frames["other"], Binding::Effector(1));
        assert_eq!(skills["track"].input_frame.as_deref(), Some("box"));
    }

    #[test]
    fn the_robot_host_example_flags_parse_and_its_unit_passes_them() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/hosts/robot-host.env"
        );
        let text = std::fs::read_to_string(path).unwrap();
        // As systemd splits an unbraced $REPRODUCER_ARGS in ExecStart=.
        let value = text
            .lines()
            .find_map(|l| l.strip_prefix("REPRODUCER_ARGS=\""))
            .and_then(|v| v.strip_suffix('"'))
            .expect("REPRODUCER_ARGS=\"...\" in the example");
        let mut argv = vec!["skillspring-reproducer", "--robot", "arm1"];
        argv.extend(value.split_whitespace());
        let args = Args::try_parse_from(argv).expect("the example's flags parse");
        // Below the joint side's 80: its clock preempts a tick, never the other way.
        assert_eq!(args.real_time.rt_priority, 79);
        assert_eq!(args.real_time.cpu, Some(1));
        assert_eq!(args.skill, "reach");
        assert_eq!(
            args.zenoh.zenoh_config.as_deref(),
            Some(Path::new("/etc/skillspring/robot-arm1.json5"))
        );
        assert!(
            !args.spin,
            "no spinning on a CPU shared with the joint side"
        );
        let unit = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/systemd/skillspring-reproducer@.service"
        ))
        .unwrap();
        for line in [
            "EnvironmentFile=/etc/skillspring/robot-%i.env",
            "ExecStart=/usr/local/bin/skillspring-reproducer --robot %i $REPRODUCER_ARGS",
            "Wants=skillspring-joint-sim@%i.service network-online.target",
            "After=skillspring-joint-sim@%i.service network-online.target",
            "LimitRTPRIO=99",
            "LimitMEMLOCK=infinity",
            "PrivateTmp=no",
        ] {
            assert!(unit.lines().any(|l| l == line), "missing {line}");
        }
    }
}
