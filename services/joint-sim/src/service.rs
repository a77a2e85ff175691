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
//! tokio runtime for zenoh and signals, which runs the push queryable (a reply task per
//! query) and the pose publisher (a task sampling the loop's pose snapshot). [`run`] joins
//! every one of them on every path, the failed ones included.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use iceoryx2::identifiers::UniqueNodeId;
use skillspring_proto::link::{panic_message, LinkError};
use skillspring_service::tasks::Replies;
use skillspring_service::Shutdown;

use crate::config::Settings;
use crate::guard::DropCounters;
use crate::plant::Plant;
use crate::pose::PoseSnapshot;
use crate::pose_publisher::{self, PoseCounts};
use crate::push::PushQueue;
use crate::stats::{LoopStatus, Statistics};
use crate::{clock, control, monitor, ports, push_query};

/// Why the process stopped with an error (exit code 1; refused settings and a plant that
/// cannot be made are refused before [`run`], exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The iceoryx2 configuration or the robot's ports could not be opened.
    #[error("{0}")]
    Ports(#[from] ports::PortError),
    /// The zenoh session could not be opened, declared on or closed.
    #[error("{0}")]
    Link(#[from] LinkError),
    /// The system refused a thread.
    #[error("cannot start the {thread} thread: {source}")]
    Spawn {
        thread: &'static str,
        source: std::io::Error,
    },
    /// A thread or task panicked (the others were still stopped and joined).
    #[error("internal error: the {task} panicked: {message}")]
    Panicked { task: &'static str, message: String },
}

/// What a run that stopped cleanly measured, and where `--stats` wants it.
#[derive(Debug, Clone)]
pub struct Report {
    pub statistics: Statistics,
    pub stats_file: Option<PathBuf>,
}

impl Report {
    /// The statistics as one JSON line on stdout (what the tests and scripts read), then in
    /// `--stats` (through a temporary file: a reader sees all or nothing). Exit code 1 if that
    /// file cannot be written.
    pub fn print(&self) -> ExitCode {
        let json = serde_json::to_string(&self.statistics).expect("statistics serialise to JSON");
        println!("{json}");
        if let Some(path) = &self.stats_file {
            if let Err(e) = write_atomically(path, &json) {
                eprintln!(
                    "error: cannot write the statistics to {}: {e}",
                    path.display()
                );
                return ExitCode::from(1);
            }
        }
        ExitCode::SUCCESS
    }
}

/// The process's logging: ours (`RUST_LOG`, stderr); iceoryx2's own console logger at
/// warnings unless `IOX2_LOG_LEVEL` says; no panic message for a panic a guard caught (it
/// is counted and answered).
pub fn init_logging() {
    skillspring_service::init_logging();
    crate::guard::quiet_caught_panics();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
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

/// Runs `plant` under `settings` until `shutdown` fires, `--seconds` pass or the loop ends by
/// itself (its ports failed); then stops and joins everything it started: the loop and monitor
/// threads, the pose publisher, the push replies, the session. `name` names the process in
/// its logs. The first error wins; the later ones are logged.
pub async fn run<P: Plant + Send + 'static>(
    name: &'static str,
    settings: Settings,
    plant: P,
    mut shutdown: Shutdown,
) -> Result<Report, RunError> {
    let iox_config = start_up(&settings)?;
    let shared = Arc::new(Shared::default());
    let (done_tx, mut done_rx) = tokio::sync::oneshot::channel();
    let loop_thread = {
        let (shared, settings, iox_config) =
            (Arc::clone(&shared), settings.clone(), iox_config.clone());
        spawn("joint-loop", move || {
            let result = run_loop_thread(name, &settings, &iox_config, &shared, plant);
            let _ = done_tx.send(());
            result
        })?
    };
    let mut first = FirstError::default();
    let remote = match &settings.endpoints {
        Some(endpoints) => first.keep(open_remote(&settings, endpoints, &shared).await),
        None => None,
    };
    let monitor = match first.is_clean() {
        true => first.keep(spawn_monitor(&settings, &iox_config, &shared)),
        false => None,
    };
    if first.is_clean() {
        let run_for = async {
            match settings.seconds {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shutdown.signalled() => tracing::info!("shutting down"),
            _ = run_for => {}
            _ = &mut done_rx => {}
        }
    }
    shared.stop.store(true, Ordering::Relaxed);
    let looped = join("control loop thread", loop_thread)
        .await
        .and_then(|r| r);
    if let Some(monitor) = monitor {
        first.keep(join("monitor thread", monitor).await);
    }
    let poses = match remote {
        Some(remote) => first.keep(remote.close().await).unwrap_or_default(),
        None => PoseCounts::default(),
    };
    let statistics = match first.0 {
        Some(e) => {
            if let Err(later) = looped {
                tracing::error!("{later}");
            }
            return Err(e);
        }
        None => looped?,
    };
    log_stopped(&statistics, &shared.drops, &poses);
    Ok(Report {
        statistics,
        stats_file: settings.stats,
    })
}

/// The first error of a run; a later one is logged (everything is still stopped and joined).
#[derive(Default)]
struct FirstError(Option<RunError>);

impl FirstError {
    fn keep<T>(&mut self, result: Result<T, RunError>) -> Option<T> {
        match result {
            Ok(v) => Some(v),
            Err(e) if self.0.is_some() => {
                tracing::error!("{e}");
                None
            }
            Err(e) => {
                self.0 = Some(e);
                None
            }
        }
    }

    fn is_clean(&self) -> bool {
        self.0.is_none()
    }

    /// `value`, unless an error was kept.
    fn into_result<T>(self, value: T) -> Result<T, RunError> {
        match self.0 {
            Some(e) => Err(e),
            None => Ok(value),
        }
    }
}

/// A thread of the process, named for `top` and the logs.
fn spawn<T: Send + 'static>(
    name: &'static str,
    body: impl FnOnce() -> T + Send + 'static,
) -> Result<std::thread::JoinHandle<T>, RunError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(body)
        .map_err(|source| RunError::Spawn {
            thread: name,
            source,
        })
}

/// Waits for a thread off the runtime's workers; its panic is [`RunError::Panicked`].
async fn join<T: Send + 'static>(
    task: &'static str,
    thread: std::thread::JoinHandle<T>,
) -> Result<T, RunError> {
    let panicked = |message| RunError::Panicked { task, message };
    match tokio::task::spawn_blocking(move || thread.join()).await {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => Err(panicked(panic_message(p.as_ref()))),
        Err(e) => Err(panicked(join_error_message(e))),
    }
}

/// The monitor thread: logs what the loop counts, sweeps dead nodes, repairs the board.
fn spawn_monitor(
    settings: &Settings,
    iox_config: &iceoryx2::config::Config,
    shared: &Arc<Shared>,
) -> Result<std::thread::JoinHandle<()>, RunError> {
    let (shared, iox_config, watchdog, robot, effectors) = (
        Arc::clone(shared),
        iox_config.clone(),
        settings.watchdog,
        settings.robot.clone(),
        settings.effectors,
    );
    spawn("joint-monitor", move || {
        monitor::run(&shared, &iox_config, &robot, effectors, watchdog)
    })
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
        limited_angular_acceleration = stats.counts.limited_angular_acceleration,
        limited_angular_velocity = stats.counts.limited_angular_velocity,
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

/// What the zenoh side declared, undeclared at exit (the pose publisher first, the session
/// last). Each part is `None` until declared, so that a failed start closes what it opened.
struct Remote {
    session: zenoh::Session,
    queryable: Option<zenoh::query::Queryable<()>>,
    /// The push queries' reply tasks.
    replies: Arc<Replies>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    /// The pose publisher's stop and task (`--pose-rate` > 0).
    poses: Option<(
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<PoseCounts>,
    )>,
}

async fn open_remote(
    settings: &Settings,
    endpoints: &skillspring_proto::link::Endpoints,
    shared: &Arc<Shared>,
) -> Result<Remote, RunError> {
    let mut remote = Remote {
        session: endpoints.open().await?,
        queryable: None,
        replies: Arc::new(Replies::default()),
        token: None,
        poses: None,
    };
    if let Err(e) = remote.declare(settings, shared).await {
        if let Err(later) = remote.close().await {
            tracing::error!("{later}");
        }
        return Err(e);
    }
    let pose_keys: Vec<String> = (0..settings.effectors)
        .map(|n| settings.keys.effector_pose(&settings.robot, n))
        .collect();
    tracing::info!(
        push = %settings.keys.joint_push(&settings.robot),
        poses = ?pose_keys,
        pose_rate_hz = settings.pose_rate_hz,
        listen = ?endpoints.listen,
        connect = ?endpoints.connect,
        zid = %remote.session.zid(),
        "zenoh ready"
    );
    Ok(remote)
}

impl Remote {
    /// The push queryable, the pose publisher, and last the liveliness token: a peer that sees
    /// it finds everything else served.
    async fn declare(&mut self, settings: &Settings, shared: &Arc<Shared>) -> Result<(), RunError> {
        let handle = tokio::runtime::Handle::current();
        let (pushes, effectors, drops, replies) = (
            Arc::clone(&shared.pushes),
            settings.effectors,
            Arc::clone(&shared.drops),
            Arc::clone(&self.replies),
        );
        // The callback checks the query (bounded work, a panic becomes an error reply) and
        // leaves the reply to a task: zenoh's receive thread never waits on the network.
        let queryable = self
            .session
            .declare_queryable(settings.keys.joint_push(&settings.robot))
            .callback(move |query| {
                let outcome = push_query::take_push_query(&query, &pushes, effectors, &drops);
                replies.spawn(&handle, push_query::reply(query, outcome));
            })
            .await
            .map_err(LinkError::from)?;
        self.queryable = Some(queryable);
        if let Some(period) = settings.pose_period {
            let publishers = pose_publisher::declare(
                &self.session,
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
            self.poses = Some((stop, task));
        }
        let token = self
            .session
            .liveliness()
            .declare_token(settings.keys.alive("joint-sim", &settings.robot))
            .await
            .map_err(LinkError::from)?;
        self.token = Some(token);
        Ok(())
    }

    /// Stops the pose publisher (its counts returned), undeclares the queryable and waits for
    /// its replies, undeclares the token and closes the session.
    async fn close(self) -> Result<PoseCounts, RunError> {
        let mut first = FirstError::default();
        let mut poses = PoseCounts::default();
        if let Some((stop, task)) = self.poses {
            let _ = stop.send(());
            let counted = task.await.map_err(|e| RunError::Panicked {
                task: "pose publisher",
                message: join_error_message(e),
            });
            poses = first.keep(counted).unwrap_or_default();
        }
        if let Some(queryable) = self.queryable {
            let _ = queryable.undeclare().await;
        }
        if let Some(message) = self.replies.join(REPLIES_FOR).await {
            first.keep::<()>(Err(RunError::Panicked {
                task: "push replies",
                message,
            }));
        }
        if let Some(token) = self.token {
            let _ = token.undeclare().await;
        }
        first.keep(
            self.session
                .close()
                .await
                .map_err(|e| LinkError::from(e).into()),
        );
        first.into_result(poses)
    }
}

/// How long the push replies in flight may take at shutdown (each is one send).
const REPLIES_FOR: std::time::Duration = std::time::Duration::from_secs(1);

/// A task's end that was not its return: its panic's message, or why it was cancelled.
fn join_error_message(e: tokio::task::JoinError) -> String {
    if e.is_panic() {
        panic_message(e.into_panic().as_ref())
    } else {
        e.to_string()
    }
}

/// Writes `text` to `path` through a temporary file and a rename, so a reader sees all or
/// nothing.
fn write_atomically(path: &Path, text: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, format!("{text}\n"))?;
    std::fs::rename(&tmp, path)
}
