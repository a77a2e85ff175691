//! The joint-control process around a plant, shared by `skillspring-joint-sim` (point masses)
//! and `skillspring-mujoco` (two arms): it owns the control clock: every period it publishes
//! the robot state on iceoryx2, wakes the reproducer, and applies the newest command to the
//! plant; without a fresh command for a few periods it holds the robot. Pushes (a hand
//! grabbed) come from a script or a zenoh query. With a zenoh session it also publishes where
//! each effector is (`FramePose`, `--pose-rate`). In teach mode (`--teach`, kinesthetic
//! teaching) commands are read and counted but never applied, and only pushes move the hands.
//!
//! Threads: the loop; a monitor that logs what the loop only counts (hold transitions,
//! errors, a plant's fault), sweeps dead iceoryx2 nodes and repairs the command board; the
//! tokio runtime for zenoh and signals, which runs the push queryable and the pose publisher
//! (a task sampling the loop's pose snapshot).

use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use iceoryx2::identifiers::UniqueNodeId;
use skillspring_proto::link::LinkError;

use crate::config::Settings;
use crate::guard::DropCounters;
use crate::plant::Plant;
use crate::pose::PoseSnapshot;
use crate::pose_publisher::{self, PoseCounts};
use crate::push::PushQueue;
use crate::stats::{LoopStatus, Statistics};
use crate::{clock, control, monitor, ports, push_query};

/// Runs the process: `settings` (refused: exit code 2), then `make_plant` from them, before
/// any thread starts (its error, a scene that does not load, an unreachable start: exit code
/// 2 too), then the loop until a signal or `--seconds`; prints the statistics. `name` names
/// the process in its logs.
pub fn main<P, E>(
    name: &'static str,
    settings: Result<Settings, crate::config::ConfigError>,
    make_plant: impl FnOnce(&Settings) -> Result<P, E>,
) -> ExitCode
where
    P: Plant + Send + 'static,
    E: std::fmt::Display,
{
    skillspring_service::init_logging();
    crate::guard::quiet_caught_panics();
    // iceoryx2 logs on its own console logger; keep it to warnings unless IOX2_LOG_LEVEL says.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let ready = settings.map_err(|e| e.to_string()).and_then(|s| {
        let plant = make_plant(&s).map_err(|e| e.to_string())?;
        Ok((s, plant))
    });
    let stats_path = ready.as_ref().ok().and_then(|(s, _)| s.stats.clone());
    let stats = match skillspring_service::serve(ready, 2, |(s, plant)| run(name, s, plant)) {
        Ok(stats) => stats,
        Err(code) => return code,
    };
    let json = serde_json::to_string(&stats).expect("statistics serialise to JSON");
    println!("{json}");
    if let Some(path) = stats_path {
        if let Err(e) = write_atomically(&path, &json) {
            eprintln!(
                "error: cannot write the statistics to {}: {e}",
                path.display()
            );
            return ExitCode::from(1);
        }
    }
    ExitCode::SUCCESS
}

#[derive(Debug, thiserror::Error)]
enum RunError {
    #[error("{0}")]
    Ports(#[from] ports::PortError),
    #[error("{0}")]
    Link(#[from] LinkError),
    #[error("the control loop thread: {0}")]
    Thread(String),
}

/// What the loop shares with the other threads.
#[derive(Default)]
pub struct Shared {
    pub stop: AtomicBool,
    pub status: LoopStatus,
    pub pushes: Arc<PushQueue>,
    /// The loop's iceoryx2 node, set once its ports are open.
    pub loop_node: OnceLock<UniqueNodeId>,
    /// The monitor asks the loop to re-attach an effector's command reader.
    pub reattach: [AtomicBool; skillspring_proto::shm::MAX_EFFECTORS],
    /// Push queries refused (oversized, not a push, queue full, a panic).
    pub drops: Arc<DropCounters>,
    /// The newest period's positions, written by the loop, read by the pose publisher.
    pub poses: PoseSnapshot,
}

async fn run<P: Plant + Send + 'static>(
    name: &'static str,
    settings: Settings,
    plant: P,
) -> Result<Statistics, RunError> {
    // Taken first, so that a signal during start-up also ends with the statistics.
    let mut shutdown = skillspring_service::Shutdown::new();
    let iox_config = start_up(&settings)?;

    let shared = Arc::new(Shared::default());
    let (done_tx, mut done_rx) = tokio::sync::oneshot::channel();
    let loop_thread = {
        let (shared, settings, iox_config) =
            (Arc::clone(&shared), settings.clone(), iox_config.clone());
        std::thread::Builder::new()
            .name("joint-loop".into())
            .spawn(move || {
                let result = run_loop_thread(name, &settings, &iox_config, &shared, plant);
                let _ = done_tx.send(result);
            })
            .map_err(|e| RunError::Thread(e.to_string()))?
    };

    let remote = match &settings.endpoints {
        Some(endpoints) => match open_remote(&settings, endpoints, &shared).await {
            Ok(remote) => Some(remote),
            Err(e) => {
                shared.stop.store(true, Ordering::Relaxed);
                let _ = tokio::task::spawn_blocking(move || loop_thread.join()).await;
                return Err(e);
            }
        },
        None => None,
    };
    let monitor = {
        let (shared, iox_config, watchdog, robot, effectors) = (
            Arc::clone(&shared),
            iox_config.clone(),
            settings.watchdog,
            settings.robot.clone(),
            settings.effectors,
        );
        std::thread::Builder::new()
            .name("joint-monitor".into())
            .spawn(move || monitor::run(&shared, &iox_config, &robot, effectors, watchdog))
            .map_err(|e| RunError::Thread(e.to_string()))?
    };

    let run_for = async {
        match settings.seconds {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let early = tokio::select! {
        _ = shutdown.signalled() => { tracing::info!("shutting down"); None }
        _ = run_for => None,
        result = &mut done_rx => Some(result),
    };
    shared.stop.store(true, Ordering::Relaxed);
    let result = match early {
        Some(result) => result,
        None => done_rx.await,
    };
    let _ = tokio::task::spawn_blocking(move || {
        let _ = loop_thread.join();
        let _ = monitor.join();
    })
    .await;
    let poses = match remote {
        Some(remote) => remote.close().await?,
        None => PoseCounts::default(),
    };
    let stats = result.map_err(|_| RunError::Thread("ended without a result".into()))??;
    log_stopped(&stats, &shared.drops, &poses);
    Ok(stats)
}

/// The iceoryx2 configuration, after removing what dead nodes left, and the start-up notes.
fn start_up(settings: &Settings) -> Result<iceoryx2::config::Config, RunError> {
    let iox_config = ports::config(settings.iox_prefix.as_deref())?;
    // A joint-sim or reproducer that was SIGKILLed left its node behind: remove it before
    // opening the services, so its ports do not occupy the slots the new peers need.
    let cleanup = ports::cleanup_dead_nodes(&iox_config);
    if cleanup.removed > 0 {
        tracing::info!(
            removed = cleanup.removed,
            "removed the resources of dead iceoryx2 nodes"
        );
    }
    if let Some(reason) = &cleanup.first_failure {
        tracing::warn!(failed = cleanup.failed, %reason, "cannot remove what dead iceoryx2 nodes left");
    }
    if let Some(damping) = settings.teach_damping {
        tracing::info!(
            teach_damping = damping,
            mass = settings.mass,
            "teach mode: commands are ignored (states say STATE_HOLDING); the effectors move \
             only with pushes, a = F / mass - teach_damping v"
        );
    }
    Ok(iox_config)
}

/// The run's figures in the log, once at the end.
fn log_stopped(stats: &Statistics, drops: &DropCounters, poses: &PoseCounts) {
    let drops = drops.snapshot();
    tracing::info!(
        periods = stats.counts.periods,
        late_wakeups = stats.counts.late_wakeups,
        worst_lateness_us = stats.worst_lateness_us,
        skipped_periods = stats.counts.skipped_periods,
        limited_periods = stats.counts.limited_periods,
        limited_acceleration = stats.counts.limited_acceleration,
        limited_velocity = stats.counts.limited_velocity,
        limited_workspace = stats.counts.limited_workspace,
        refused_oversized = drops.oversized,
        refused_undecodable = drops.undecodable,
        refused_queue_full = drops.queue_full,
        refused_panics = drops.panics,
        ignored_commands = stats.counts.ignored_commands,
        poses_published = poses.published,
        pose_put_errors = poses.put_errors,
        "stopped"
    );
}

/// The loop thread: its real-time setup, its ports (iceoryx2 ports stay on the thread that
/// made them), then the loop.
fn run_loop_thread<P: Plant>(
    name: &'static str,
    settings: &Settings,
    iox_config: &iceoryx2::config::Config,
    shared: &Shared,
    mut plant: P,
) -> Result<Statistics, RunError> {
    if !clock::lower_timer_slack() {
        tracing::warn!(
            "cannot lower the loop thread's timer slack: wake-ups may be up to 50 us later"
        );
    }
    for warning in settings.real_time.apply_to_this_thread() {
        warning.log();
    }
    let mut ports = ports::RobotPorts::open(iox_config, &settings.robot, settings.effectors)?;
    let _ = shared.loop_node.set(ports.node_id());
    tracing::info!(
        robot = %settings.robot,
        effectors = settings.effectors,
        period_us = settings.period.as_micros() as u64,
        watchdog = settings.watchdog,
        spin_us = settings.spin.as_micros() as u64,
        rt_priority = settings.real_time.priority(),
        cpu = ?settings.real_time.cpu(),
        iox_prefix = settings.iox_prefix.as_deref().unwrap_or("(iceoryx2 default)"),
        scripted_pushes = settings.script.len(),
        teach = settings.teach_damping.is_some(),
        max_acceleration = settings.limits.max_acceleration,
        max_velocity = settings.limits.max_velocity,
        workspace_min = ?settings.limits.workspace_min,
        workspace_max = ?settings.limits.workspace_max,
        "{name} ready"
    );
    let inputs = control::Inputs {
        stop: &shared.stop,
        pushes: &shared.pushes,
        status: &shared.status,
        reattach: &shared.reattach,
        poses: &shared.poses,
    };
    Ok(control::run(settings, &mut plant, &mut ports, inputs))
}

/// What the zenoh side declared, undeclared at exit (the pose publisher first).
struct Remote {
    session: zenoh::Session,
    queryable: zenoh::query::Queryable<()>,
    token: zenoh::liveliness::LivelinessToken,
    /// The pose publisher's stop and task (`--pose-rate` > 0).
    poses: Option<(
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<PoseCounts>,
    )>,
}

impl Remote {
    /// Stops the pose publisher (its counts returned) and closes the session.
    async fn close(self) -> Result<PoseCounts, RunError> {
        let mut poses = PoseCounts::default();
        if let Some((stop, task)) = self.poses {
            let _ = stop.send(());
            poses = task.await.unwrap_or_default();
        }
        let _ = self.queryable.undeclare().await;
        let _ = self.token.undeclare().await;
        self.session.close().await.map_err(LinkError::from)?;
        Ok(poses)
    }
}

async fn open_remote(
    settings: &Settings,
    endpoints: &skillspring_proto::link::Endpoints,
    shared: &Arc<Shared>,
) -> Result<Remote, RunError> {
    let session = endpoints.open().await?;
    let key = settings.keys.joint_push(&settings.robot);
    let handle = tokio::runtime::Handle::current();
    let (pushes, effectors, drops) = (
        Arc::clone(&shared.pushes),
        settings.effectors,
        Arc::clone(&shared.drops),
    );
    // The callback checks the query (bounded work, a panic becomes an error reply) and leaves
    // the reply to a task: zenoh's receive thread never waits on the network.
    let queryable = session
        .declare_queryable(&key)
        .callback(move |query| {
            let outcome = push_query::take_push_query(&query, &pushes, effectors, &drops);
            handle.spawn(push_query::reply(query, outcome));
        })
        .await
        .map_err(LinkError::from)?;
    let token = session
        .liveliness()
        .declare_token(settings.keys.alive("joint-sim", &settings.robot))
        .await
        .map_err(LinkError::from)?;
    let poses = match settings.pose_period {
        Some(period) => {
            let publishers = pose_publisher::declare(
                &session,
                &settings.keys,
                &settings.robot,
                settings.effectors,
            )
            .await?;
            let (stop, stopped) = tokio::sync::oneshot::channel();
            let shared = Arc::clone(shared);
            let task = tokio::spawn(async move {
                pose_publisher::run(publishers, &shared.poses, period, stopped).await
            });
            Some((stop, task))
        }
        None => None,
    };
    let pose_keys: Vec<String> = (0..settings.effectors)
        .map(|n| settings.keys.effector_pose(&settings.robot, n))
        .collect();
    tracing::info!(
        push = %key,
        poses = ?pose_keys,
        pose_rate_hz = settings.pose_rate_hz,
        listen = ?endpoints.listen,
        connect = ?endpoints.connect,
        zid = %session.zid(),
        "zenoh ready"
    );
    Ok(Remote {
        session,
        queryable,
        token,
        poses,
    })
}

/// Writes `text` to `path` through a temporary file and a rename, so a reader sees all or
/// nothing.
fn write_atomically(path: &Path, text: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, format!("{text}\n"))?;
    std::fs::rename(&tmp, path)
}
