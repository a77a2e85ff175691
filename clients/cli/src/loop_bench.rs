//! `skill loop-bench --seconds S`: the three robot-side processes (trainer, reproducer,
//! joint-sim) started here on loopback with a private iceoryx2 prefix, a model trained on
//! generated demos (3-D, 3 frames), the goal frame streamed at 100 Hz, the skill restarted
//! every 2.5 s, for S seconds at 1 kHz; then one JSON object with the loop's figures on stdout
//! (and a one-line summary on stderr). `missed_commands` counts every period the joint side had
//! no fresh command, the start-up ones before the reproducer's first command included;
//! `missed_after_attach` (and `missed_after_attach_percent` of `periods_after_attach`) only
//! those after it: the ones the running loop missed.
//!
//! `--arms 2`: two effectors and a reproducer per arm (`--effector 0`, `--effector 1`), both on
//! skill `reach`, each with its distractor frame bound to the other arm's effector
//! (`effector:N`), so that one of its frames moves every tick; the JSON gets `arms`, each
//! reproducer's figures (the top-level ones stay arm 0's), and a summary line per arm.
//!
//! `--robot mujoco`: the same benchmark twice in one invocation, one run after the other with
//! the same trainer and model: first on joint-sim, then on skillspring-mujoco (two Franka Panda
//! arms in MuJoCo) as the joint side, so that the two plants are measured side by side. The JSON
//! is then one object with each run's under its plant's name (`joint-sim`, `mujoco`), and stderr
//! ends with a table of both. Every run's object says its `plant`, and holds the joint side's
//! statistics under `joint_sim` or `mujoco` and its period work (`joint_work_p50_us`,
//! `joint_work_p99_us`: waking to the notification sent).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachSituation, ReachTask};
use skillspring_proto::files::{DemosFile, FrameOffset, Rows};
use skillspring_proto::keys::{Keys, DEFAULT_PREFIX};
use skillspring_proto::link::{encoding, payload};
use skillspring_proto::wire::{unix_ns, ControlCommand, FramePose, ReproducerControl};

use crate::connection::LinkArgs;
use crate::error::CliError;
use crate::io::{read_json, write_json};

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sibling(name: &str) -> Result<PathBuf, CliError> {
    let exe =
        std::env::current_exe().map_err(|e| CliError::Usage(format!("cannot find myself: {e}")))?;
    let path = exe.with_file_name(name);
    if path.exists() {
        Ok(path)
    } else {
        Err(CliError::Usage(format!(
            "{} not found beside skill: build the workspace (cargo build --release --workspace)",
            path.display()
        )))
    }
}

fn spawn(name: &str, args: &[&str], log: &Path) -> Result<Proc, CliError> {
    let log_file = std::fs::File::create(log).map_err(|source| CliError::Write {
        path: log.to_path_buf(),
        source,
    })?;
    Command::new(sibling(name)?)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .map(Proc)
        .map_err(|e| CliError::Usage(format!("cannot start {name}: {e}")))
}

/// The joint side the benchmark runs on (`--robot`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Plant {
    /// skillspring-joint-sim: a point mass per hand.
    JointSim,
    /// skillspring-mujoco: two Franka Panda arms in MuJoCo.
    Mujoco,
}

impl Plant {
    /// Its name, as `--robot` and the JSON say it.
    pub fn name(self) -> &'static str {
        match self {
            Plant::JointSim => "joint-sim",
            Plant::Mujoco => "mujoco",
        }
    }

    fn binary(self) -> &'static str {
        match self {
            Plant::JointSim => "skillspring-joint-sim",
            Plant::Mujoco => "skillspring-mujoco",
        }
    }

    /// The key of the joint side's statistics in a run's JSON.
    fn stats_key(self) -> &'static str {
        match self {
            Plant::JointSim => "joint_sim",
            Plant::Mujoco => "mujoco",
        }
    }

    /// The runs `--robot self` makes: joint-sim alone, or joint-sim then MuJoCo.
    pub fn runs(self) -> &'static [Plant] {
        match self {
            Plant::JointSim => &[Plant::JointSim],
            Plant::Mujoco => &[Plant::JointSim, Plant::Mujoco],
        }
    }
}

fn terminate(p: &Proc) {
    let _ = Command::new("kill")
        .args(["-TERM", &p.0.id().to_string()])
        .status();
}

fn wait_exit(p: &mut Proc, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = p.0.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn free_port() -> Result<u16, CliError> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| CliError::Usage(format!("no free loopback port: {e}")))
}

pub fn run(seconds: f64, arms: usize, robot: Plant, keep: Option<&Path>) -> Result<(), CliError> {
    if !(seconds > 0.0 && seconds <= 3600.0) {
        return Err(CliError::Usage("--seconds must be in (0, 3600]".into()));
    }
    if !(1..=2).contains(&arms) {
        return Err(CliError::Usage(format!(
            "--arms must be 1 or 2, got {arms}"
        )));
    }
    let dir = match keep {
        Some(d) => d.to_path_buf(),
        None => std::env::temp_dir().join(format!("skill-loop-bench-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).map_err(|source| CliError::Write {
        path: dir.clone(),
        source,
    })?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let data = dir.join("trainer-data");
    let _ = std::fs::remove_dir_all(&data);
    let _trainer = spawn(
        "skillspring-trainer",
        &[
            "--listen",
            &endpoint,
            "--data-dir",
            data.to_str().unwrap_or("data"),
        ],
        &dir.join("trainer.log"),
    )?;
    let size = TaskSize::for_runs(robot);
    train_reach(&dir, &endpoint, size)?;

    let situation = size.situation(random_situation(3, true, &mut Rng::seed(5)));
    let plants = robot.runs();
    let mut runs = serde_json::Map::new();
    for &plant in plants {
        // Side by side, each run's files in a folder of its own.
        let run_dir = if plants.len() > 1 {
            dir.join(plant.name())
        } else {
            dir.clone()
        };
        std::fs::create_dir_all(&run_dir).map_err(|source| CliError::Write {
            path: run_dir.clone(),
            source,
        })?;
        let out = bench_once(plant, &run_dir, &endpoint, &situation, seconds, arms)?;
        runs.insert(plant.name().to_string(), out);
    }
    if plants.len() > 1 {
        println!("{}", serde_json::Value::Object(runs.clone()));
        side_by_side(&runs);
    } else if let Some((_, out)) = runs.into_iter().next() {
        println!("{out}");
    }
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// One run of the benchmark on `plant`, its files in `dir`: its figures ([`report`]).
fn bench_once(
    plant: Plant,
    dir: &Path,
    endpoint: &str,
    situation: &ReachSituation,
    seconds: f64,
    arms: usize,
) -> Result<serde_json::Value, CliError> {
    let joint_stats = dir.join(format!("{}.stats.json", plant.name()));
    let repro_stats: Vec<PathBuf> = match arms {
        1 => vec![dir.join("reproducer.stats.json")],
        _ => (0..arms)
            .map(|e| dir.join(format!("reproducer-{e}.stats.json")))
            .collect(),
    };
    let (mut joint, mut repros) =
        spawn_loop(plant, dir, endpoint, situation, &joint_stats, &repro_stats)?;
    drive(endpoint, situation, seconds, arms)?;
    for repro in &repros {
        terminate(repro);
    }
    for repro in &mut repros {
        wait_exit(repro, Duration::from_secs(5));
    }
    terminate(&joint);
    wait_exit(&mut joint, Duration::from_secs(5));
    let repro_stats = repro_stats
        .iter()
        .map(|p| read_json(p))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(report(
        plant,
        seconds,
        &repro_stats,
        &read_json(&joint_stats)?,
    ))
}

/// The reach task's size: as generated (reaches of 0.6-1 m) for point masses; for the Panda
/// arms scaled down and moved in front of the right arm, so that both arms reach the goal
/// without running into their joint limits (the generated reaches are longer than a Panda's
/// workspace in front of it). A `--robot mujoco` run uses the arms' size for both plants: the
/// same task side by side.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TaskSize {
    scale: f64,
    /// Where the situation's start frame is moved to (m); none: where it was generated.
    start: Option<[f64; 3]>,
}

impl TaskSize {
    fn for_runs(robot: Plant) -> TaskSize {
        match robot {
            Plant::JointSim => TaskSize {
                scale: 1.0,
                start: None,
            },
            // 0.24-0.4 m reaches from 0.3 m in front of the right shoulder's side; the left
            // arm starts 0.3 m to its left (`spawn_loop`).
            Plant::Mujoco => TaskSize {
                scale: 0.4,
                start: Some([0.3, -0.2, -0.1]),
            },
        }
    }

    fn demos(self, mut file: DemosFile) -> DemosFile {
        let s = self.scale;
        let scale_rows = |rows: &mut Rows| rows.iter_mut().flatten().for_each(|v| *v *= s);
        for demo in &mut file.demos {
            scale_rows(&mut demo.x);
            demo.dx.as_mut().map(scale_rows);
            demo.ddx.as_mut().map(scale_rows);
            for frame in &mut demo.frames {
                match &mut frame.b {
                    FrameOffset::Constant(b) => b.iter_mut().for_each(|v| *v *= s),
                    FrameOffset::Moving(rows) => scale_rows(rows),
                }
            }
        }
        file
    }

    fn situation(self, mut situation: ReachSituation) -> ReachSituation {
        let origin = situation.start.b.clone();
        let to = self
            .start
            .map_or(origin.clone(), |p| nalgebra::DVector::from_column_slice(&p));
        for frame in [&mut situation.start, &mut situation.goal]
            .into_iter()
            .chain(situation.distractor.as_mut())
        {
            frame.b = &to + (&frame.b - &origin) * self.scale;
        }
        situation
    }
}

/// Adds generated reach demos (sized by `size`) to the trainer (retrying while it starts) and
/// trains skill `reach` on them, with this very `skill`.
fn train_reach(dir: &Path, endpoint: &str, size: TaskSize) -> Result<(), CliError> {
    let me = std::env::current_exe().map_err(|e| CliError::Usage(e.to_string()))?;
    let demos = dir.join("reach.demos.json");
    write_json(
        &demos,
        &size.demos(reach_demos(&ReachTask {
            dim: 3,
            demos: 6,
            ..ReachTask::default()
        })),
    )?;
    let skill = |args: &[&str]| {
        Command::new(&me)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .status()
            .map(|s| s.success())
            .unwrap_or(false)
    };
    let mut added = false;
    for _ in 0..50 {
        if skill(&[
            "demo",
            "add",
            "--skill",
            "reach",
            demos.to_str().unwrap_or_default(),
            "--connect",
            endpoint,
            "--timeout",
            "1",
        ]) {
            added = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    if !added
        || !skill(&[
            "train",
            "--skill",
            "reach",
            "--components",
            "6",
            "--wait",
            "--connect",
            endpoint,
        ])
    {
        return Err(CliError::Usage(format!(
            "training through the trainer failed; see {}",
            dir.join("trainer.log").display()
        )));
    }
    Ok(())
}

/// Starts the joint side `plant` at the situation's start (a second effector 0.3 m beside it)
/// and a reproducer of skill `reach` per stats file in `repro_stats` (one per arm), on an
/// iceoryx2 prefix of the run's own.
fn spawn_loop(
    plant: Plant,
    dir: &Path,
    endpoint: &str,
    situation: &ReachSituation,
    joint_stats: &Path,
    repro_stats: &[PathBuf],
) -> Result<(Proc, Vec<Proc>), CliError> {
    let arms = repro_stats.len();
    let b = &situation.start.b;
    let starts: Vec<String> = (0..arms)
        .map(|e| format!("{},{},{}", b[0], b[1] + 0.3 * e as f64, b[2]))
        .collect();
    let prefix = match plant {
        Plant::JointSim => format!("sklbench{}_", std::process::id()),
        Plant::Mujoco => format!("sklbench{}mj_", std::process::id()),
    };
    let effectors = arms.to_string();
    let mut args = vec!["--robot", "bench", "--iox-prefix", &prefix];
    args.extend(["--effectors", &effectors]);
    for start in &starts {
        args.extend(["--start", start]);
    }
    args.extend(["--stats", joint_stats.to_str().unwrap_or_default()]);
    let joint = spawn(
        plant.binary(),
        &args,
        &dir.join(format!("{}.log", plant.name())),
    )?;
    let mut repros = Vec::with_capacity(arms);
    for (e, stats) in repro_stats.iter().enumerate() {
        let (effector, other) = (e.to_string(), format!("distractor=effector:{}", 1 - e));
        let mut args = vec![
            "--robot",
            "bench",
            "--skill",
            "reach",
            "--iox-prefix",
            &prefix,
        ];
        args.extend(["--connect", endpoint, "--autostart"]);
        args.extend(["--stats", stats.to_str().unwrap_or_default()]);
        let log = if arms == 1 {
            dir.join("reproducer.log")
        } else {
            // The other arm, a frame that moves every tick.
            args.extend(["--effector", &effector, "--frame", &other]);
            dir.join(format!("reproducer-{e}.log"))
        };
        repros.push(spawn("skillspring-reproducer", &args, &log)?);
    }
    Ok((joint, repros))
}

/// For `seconds`: streams the frames (the goal wobbling, as from motion capture; with two arms
/// not the distractor, which is the other arm) and restarts the skill every 2.5 s.
fn drive(
    endpoint: &str,
    situation: &ReachSituation,
    seconds: f64,
    arms: usize,
) -> Result<(), CliError> {
    let runtime = skillspring_service::runtime(1).map_err(|e| CliError::Usage(e.to_string()))?;
    let keys = Keys::new(DEFAULT_PREFIX).expect("the default prefix is valid");
    let link = LinkArgs {
        connect: vec![endpoint.to_string()],
        ..LinkArgs::default()
    };
    runtime.block_on(async {
        let session = link
            .endpoints()
            .open()
            .await
            .map_err(|e| CliError::Usage(e.to_string()))?;
        let begun = Instant::now();
        let mut last_reset = Instant::now();
        let frames = [
            ("start", &situation.start),
            ("goal", &situation.goal),
            (
                "distractor",
                situation
                    .distractor
                    .as_ref()
                    .expect("generated with a distractor"),
            ),
        ];
        while begun.elapsed().as_secs_f64() < seconds {
            let wobble = 0.02 * (begun.elapsed().as_secs_f64() * 2.0).sin();
            for (name, f) in frames {
                if arms > 1 && name == "distractor" {
                    continue;
                }
                let mut pose = FramePose {
                    a: f.a.transpose().as_slice().to_vec(),
                    b: f.b.as_slice().to_vec(),
                    captured_ns: unix_ns(),
                };
                if name == "goal" {
                    pose.b[1] += wobble; // a live goal, as from motion capture
                }
                let _ = session
                    .put(keys.frame("reach", name), payload(&pose))
                    .encoding(encoding::<FramePose>())
                    .await;
            }
            if last_reset.elapsed() > Duration::from_millis(2500) {
                last_reset = Instant::now();
                restart(&session, &keys).await;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let _ = session.close().await;
        Ok::<(), CliError>(())
    })
}

/// Reset, then start, every reproducer of robot `bench` (each arm's: target all).
async fn restart(session: &zenoh::Session, keys: &Keys) {
    for command in [ControlCommand::Reset, ControlCommand::Start] {
        let c = ReproducerControl {
            time_scale: 1.0,
            ..ReproducerControl::new(command)
        };
        let Ok(replies) = session
            .get(keys.reproducer_control("bench"))
            .payload(payload(&c))
            .encoding(encoding::<ReproducerControl>())
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(1))
            .await
        else {
            continue;
        };
        // Every arm's answer: the next command goes once each has applied this one.
        while replies.recv_async().await.is_ok() {}
    }
}

/// A reproducer's loop figures (its statistics' keys), each arm's; the top level has the
/// latency and tick ones beside joint-sim's.
const LOOP_FIGURES: [&str; 9] = [
    "ticks",
    "late_ticks",
    "latency_p50_us",
    "latency_p99_us",
    "latency_p999_us",
    "latency_max_us",
    "tick_p50_us",
    "tick_p99_us",
    "tick_max_us",
];

fn copy_loop_figures(r: &serde_json::Value, out: &mut serde_json::Value, keys: &[&str]) {
    for &key in keys {
        out[key] = r[key].clone();
    }
}

/// The loop's figures from the reproducers' (`arms`, one per arm) and the joint side's (`j`)
/// statistics: one JSON object (arm 0's at the top level, every arm's in `arms` when there are
/// two), a summary line per arm on stderr.
fn report(
    plant: Plant,
    seconds: f64,
    arms: &[serde_json::Value],
    j: &serde_json::Value,
) -> serde_json::Value {
    let r = &arms[0];
    // The periods without a fresh command once the reproducer attached (its first fresh
    // command), apart from the start-up ones before it, and as a share of those periods.
    let after = j["periods_after_attach"].as_u64().unwrap_or(0);
    let missed_after = j["missed_after_attach"].as_u64().unwrap_or(0);
    let percent = (after > 0).then(|| 100.0 * missed_after as f64 / after as f64);
    let mut out = serde_json::json!({
        "plant": plant.name(),
        "seconds": seconds,
        "ticks": r["ticks"],
        "late_ticks": r["late_ticks"],
        "missed_commands": j["missed_commands"],
        "missed_after_attach": j["missed_after_attach"],
        "periods_after_attach": j["periods_after_attach"],
        "missed_after_attach_percent": percent,
        "joint_periods": j["periods"],
        "joint_late_wakeups": j["late_wakeups"],
        "joint_worst_lateness_us": j["worst_lateness_us"],
        "joint_work_p50_us": j["work_us"]["p50"],
        "joint_work_p99_us": j["work_us"]["p99"],
        "joint_limited_periods": j["limited_periods"],
        "reproducer": r,
    });
    out[plant.stats_key()] = j.clone();
    copy_loop_figures(r, &mut out, &LOOP_FIGURES[2..8]);
    if arms.len() > 1 {
        out["arms"] = arms
            .iter()
            .enumerate()
            .map(|(e, r)| {
                let mut arm = serde_json::json!({ "effector": e, "reproducer": r });
                copy_loop_figures(r, &mut arm, &LOOP_FIGURES);
                arm
            })
            .collect();
        for (e, r) in arms.iter().enumerate() {
            eprintln!(
                "loop-bench arm {e}: {} ticks, latency p50 {} / p99 {} / p99.9 {} us, tick p50 {} / p99 {} / max {} us",
                r["ticks"],
                r["latency_p50_us"],
                r["latency_p99_us"],
                r["latency_p999_us"],
                r["tick_p50_us"],
                r["tick_p99_us"],
                r["tick_max_us"]
            );
        }
    }
    eprintln!(
        "loop-bench on {}: {} ticks, latency p50 {} / p99 {} / p99.9 {} us; {} of {} periods \
         without a fresh command after the reproducer attached ({}), {} in all with start-up; \
         joint period work p50 {} / p99 {} us",
        plant.name(),
        r["ticks"],
        r["latency_p50_us"],
        r["latency_p99_us"],
        r["latency_p999_us"],
        missed_after,
        after,
        percent.map_or("-".to_string(), |p| format!("{p:.3} %")),
        j["missed_commands"],
        j["work_us"]["p50"],
        j["work_us"]["p99"]
    );
    out
}

/// The runs' main figures side by side on stderr, one column per plant.
fn side_by_side(runs: &serde_json::Map<String, serde_json::Value>) {
    // Each row: its label and where its figure is in a run's JSON (`-` where a run has none).
    let rows = [
        ("joint period work p99 (us)", "/joint_work_p99_us"),
        ("missed after attach (%)", "/missed_after_attach_percent"),
        ("state-to-command p99 (us, arm 0)", "/latency_p99_us"),
        ("tick p99 (us, arm 0)", "/reproducer/tick_p99_us"),
        (
            "joint wake-up lateness max (us)",
            "/joint_worst_lateness_us",
        ),
        ("periods clamped by a limit", "/joint_limited_periods"),
        (
            "arm 0 largest |torque| / limit",
            "/mujoco/arms/0/max_torque_ratio",
        ),
        (
            "arm 1 largest |torque| / limit",
            "/mujoco/arms/1/max_torque_ratio",
        ),
    ];
    let cell = |v: Option<&serde_json::Value>| match v {
        Some(v) if v.is_f64() => format!("{:.3}", v.as_f64().unwrap_or(f64::NAN)),
        Some(v) if !v.is_null() => v.to_string(),
        _ => "-".to_string(),
    };
    eprint!(
        "loop-bench side by side, one run after the other:\n{:34}",
        ""
    );
    for plant in runs.keys() {
        eprint!("{plant:>12}");
    }
    eprintln!();
    for (label, pointer) in rows {
        eprint!("{label:34}");
        for out in runs.values() {
            eprint!("{:>12}", cell(out.pointer(pointer)));
        }
        eprintln!();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arms_task_is_the_generated_one_scaled_about_its_start_and_moved() {
        let generated = random_situation(3, true, &mut Rng::seed(5));
        let reach = (&generated.goal.b - &generated.start.b).norm();
        assert!(reach > 0.6, "{reach}");
        // Point masses: as generated.
        let same = TaskSize::for_runs(Plant::JointSim).situation(generated.clone());
        assert_eq!(same.goal.b, generated.goal.b);
        let arms = TaskSize::for_runs(Plant::Mujoco);
        let sized = arms.situation(generated.clone());
        assert_eq!(sized.start.b.as_slice(), &[0.3, -0.2, -0.1]);
        let scaled = (&sized.goal.b - &sized.start.b).norm();
        assert!((scaled - 0.4 * reach).abs() < 1e-12, "{scaled} for {reach}");
        // The frames keep their rotations; the demos scale with the situation.
        assert_eq!(sized.goal.a, generated.goal.a);
        let demos = reach_demos(&ReachTask::default());
        let small = arms.demos(demos.clone());
        let (x, x_small) = (&demos.demos[0].x, &small.demos[0].x);
        assert!((x_small[7][1] - 0.4 * x[7][1]).abs() < 1e-15);
        match (&demos.demos[0].frames[1].b, &small.demos[0].frames[1].b) {
            (FrameOffset::Constant(b), FrameOffset::Constant(b_small)) => {
                assert!((b_small[0] - 0.4 * b[0]).abs() < 1e-15)
            }
            (b, _) => panic!("a constant goal frame expected, got {b:?}"),
        }
    }
}
