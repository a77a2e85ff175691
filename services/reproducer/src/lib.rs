//! skillspring-reproducer: what runs on the robot, a library ([`Config`], [`run`]) and a thin
//! binary. The model and the frames arrive over zenoh (`handlers`, `prepare`), are handed to
//! the real-time thread lock-free (`handover`), and the thread (`rt`) turns every robot state
//! from the joint-control process into a command (`core`) over iceoryx2 shared memory. What
//! arrives from the network passes `guard` first: size limits, caught panics, counted drops; a
//! model must match the binding (`accept`). Layout of [`run`]: `config` (flags and bindings
//! file, checked once) -> zenoh session with `handlers` (model, frames, control) -> the
//! real-time thread (one `core::Core::step` per state) -> telemetry and statistics out until
//! the shutdown.

pub mod accept;
pub mod config;
pub mod core;
pub mod guard;
pub mod handlers;
pub mod handover;
pub mod prepare;
pub mod rt;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use skillspring_proto::link::{encoding, panic_message, payload, LinkError};
use skillspring_proto::wire::*;
use skillspring_service::tasks::{self, Replies};
use skillspring_service::Shutdown;
use zenoh::Session;

pub use crate::config::{Args, Config};
use crate::core::{Shared, Transition};
use crate::guard::DropCounts;
use crate::handlers::{fetch_model, AfterLoop, Follow, Origin};
use crate::handover::Ring;
use crate::rt::LoopConfig;

/// What a run that stopped cleanly did: the loop's statistics (the binary prints them).
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub stats: LoopStats,
}

/// Why the reproducer stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The zenoh session could not be opened, or declared on.
    #[error("{0}")]
    Link(#[from] LinkError),
    /// A skill's frames cannot be followed (more than `core::MAX_FRAMES` streamed, a source
    /// without a key).
    #[error("{0}")]
    Bindings(String),
    /// The real-time thread could not be started.
    #[error("cannot start the real-time thread: {0}")]
    Thread(std::io::Error),
    /// The loop could not attach to the robot's shared memory (iceoryx2: node, services,
    /// command board).
    #[error("shared memory: {0}")]
    Attach(#[from] rt::LoopError),
    /// The statistics file (`--stats`) could not be written.
    #[error("--stats {}: {source}", path.display())]
    Stats {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A thread or task of the reproducer panicked (the others were still stopped).
    #[error("internal error: the reproducer's {task} panicked: {message}")]
    Panicked { task: &'static str, message: String },
}

fn link(e: zenoh::Error) -> RunError {
    RunError::Link(LinkError::from(e))
}

const MINUTE: Duration = Duration::from_secs(60);
/// How often the latest model is asked for until one is accepted, and after (each query is
/// bounded by its 2 s timeout and the model size limit): a model published while the link was
/// down is picked up when it returns.
const FIRST_MODEL_POLL: Duration = Duration::from_millis(500);
const MODEL_POLL: Duration = Duration::from_secs(2);
/// How long a control reply waits for the loop to apply the command (without a joint side
/// there are no ticks).
const CONTROL_WAIT: Duration = Duration::from_millis(100);

/// Follows `config`'s skill and runs the loop until `shutdown` fires (or the loop thread
/// ends), then stops everything it started: the control queryable (its replies in flight
/// joined), the model poll (joined), the loop thread (joined, its statistics returned) and the
/// session.
pub async fn run(config: Config, mut shutdown: Shutdown) -> Result<Report, RunError> {
    let session = config.endpoints.open().await?;
    let (keys, robot) = (config.keys.clone(), config.robot.clone());
    let loop_config = LoopConfig {
        robot: robot.clone(),
        iox_prefix: config.iox_prefix.clone(),
        spin: config.spin,
        core: config.core,
    };
    let stats_path = config.stats.clone();
    let real_time = config.real_time;
    let shared = Arc::new(Shared::default());
    let follow = Arc::new(Follow::new(config).map_err(RunError::Bindings)?);

    let (inputs, trainer_seen) = declare_inputs(&session, &shared, &follow).await?;
    let replies = Arc::new(Replies::default());
    let control = declare_control(&session, &shared, &follow, &replies).await?;
    // One token per effector driven: a client counts the replies to wait for by them.
    let effector = follow.config().core.effector as u64;
    let token = session
        .liveliness()
        .declare_token(keys.alive_reproducer(&robot, effector))
        .await
        .map_err(link)?;
    let poll = tokio::spawn(poll_models(
        session.clone(),
        Arc::clone(&shared),
        Arc::clone(&follow),
        trainer_seen,
    ));

    let stats_ring: Arc<Ring<LoopStats, 8>> = Arc::new(Ring::new(LoopStats::default()));
    let rt = spawn_loop(&shared, loop_config, real_time, &stats_ring);
    if let Ok(rt) = &rt {
        tracing::info!(
            robot = %robot,
            skill = %follow.skill(),
            rt_priority = real_time.priority(),
            cpu = ?real_time.cpu(),
            "reproducer running"
        );
        publish_until_signal(&session, &shared, &follow, &stats_ring, rt, &mut shutdown).await;
    }

    // The one shutdown path: stop the loop and the tasks, join them, close the session.
    shared.inputs.shut_down();
    drop((control, token, inputs));
    let mut failure = (replies.join(REPLIES_FOR).await).map(|m| panic_error("control reply", m));
    poll.abort();
    failure = failure.or(panicked("model poll", poll.await));
    let stats = match rt {
        Ok(rt) => join_loop(rt).await,
        Err(e) => Err(e),
    };
    let _ = session.close().await;
    if let Some(e) = failure {
        return Err(e);
    }
    let stats = stats?;
    if let Some(path) = stats_path {
        let json = serde_json::to_string(&stats).expect("plain data");
        std::fs::write(&path, &json).map_err(|source| RunError::Stats { path, source })?;
    }
    log_exit(&stats, &shared, &follow);
    Ok(Report { stats })
}

type LoopThread = std::thread::JoinHandle<Result<LoopStats, rt::LoopError>>;

/// Starts the real-time thread: its real-time settings, then `rt::run` until the shutdown,
/// its statistics about once a second into `stats_ring`.
fn spawn_loop(
    shared: &Arc<Shared>,
    loop_config: LoopConfig,
    real_time: skillspring_service::rt::RealTime,
    stats_ring: &Arc<Ring<LoopStats, 8>>,
) -> Result<LoopThread, RunError> {
    let (s, r) = (Arc::clone(shared), Arc::clone(stats_ring));
    std::thread::Builder::new()
        .name("rt-loop".into())
        .spawn(move || {
            // Before the loop is armed: applying allocates, the loop must not.
            for warning in real_time.apply_to_this_thread() {
                warning.log();
            }
            rt::run(
                s,
                loop_config,
                || {},
                |stats| {
                    let _ = r.push(stats);
                },
            )
        })
        .map_err(RunError::Thread)
}

/// Waits (off the runtime's threads) for the loop thread that was told to stop.
async fn join_loop(rt: LoopThread) -> Result<LoopStats, RunError> {
    let message = match tokio::task::spawn_blocking(move || rt.join()).await {
        Ok(Ok(ended)) => return Ok(ended?),
        Ok(Err(p)) => panic_message(p.as_ref()),
        Err(e) => e.to_string(),
    };
    Err(panic_error("real-time thread", message))
}

/// A joined task's panic, logged, as the run's error; cancelled (aborted at shutdown) is a
/// task's normal end.
fn panicked(task: &'static str, joined: Result<(), tokio::task::JoinError>) -> Option<RunError> {
    tasks::panicked(joined).map(|message| panic_error(task, message))
}

fn panic_error(task: &'static str, message: String) -> RunError {
    tracing::error!(task, "panicked: {message}");
    RunError::Panicked { task, message }
}

/// How long the control replies in flight may take at shutdown (each waits at most
/// `CONTROL_WAIT` for the loop, then sends).
const REPLIES_FOR: Duration = Duration::from_secs(1);

/// The model and frame subscribers and the trainers' liveliness subscriber (declared as long
/// as the first value returned lives), and what wakes the model poll when a trainer appears.
async fn declare_inputs(
    session: &Session,
    shared: &Arc<Shared>,
    follow: &Arc<Follow>,
) -> Result<(impl Sized, Arc<tokio::sync::Notify>), RunError> {
    let keys = follow.config().keys.clone();
    let (s, f, k) = (Arc::clone(shared), Arc::clone(follow), keys.clone());
    let models = session
        .declare_subscriber(keys.models_all())
        .callback(move |sample| {
            f.drops.receive(sample.key_expr().as_str(), || {
                f.receive_model(&s, &k, &sample)
            })
        })
        .await
        .map_err(link)?;
    // A trainer that appears (started, or its link back) is asked for the model at once.
    let trainer_seen = Arc::new(tokio::sync::Notify::new());
    let seen = Arc::clone(&trainer_seen);
    let trainers = session
        .liveliness()
        .declare_subscriber(keys.alive_all("trainer"))
        .callback(move |sample| {
            if sample.kind() == zenoh::sample::SampleKind::Put {
                seen.notify_one();
            }
        })
        .await
        .map_err(link)?;
    // Frame streams of every skill (the followed one is read): latest pose wins, into its slot.
    let (s, f) = (Arc::clone(shared), Arc::clone(follow));
    let frames = session
        .declare_subscriber(keys.frames_all())
        .callback(move |sample| {
            f.drops
                .receive(sample.key_expr().as_str(), || f.receive_frame(&s, &sample))
        })
        .await
        .map_err(link)?;
    // Every bound source of every skill: only the followed skill's frames bound to it read it.
    let mut sources = Vec::new();
    for (source, key) in follow.config().sources().map_err(RunError::Bindings)? {
        let (s, f) = (Arc::clone(shared), Arc::clone(follow));
        let subscriber = session
            .declare_subscriber(key)
            .callback(move |sample| {
                f.drops.receive(sample.key_expr().as_str(), || {
                    f.receive_source(&s, &source, &sample)
                })
            })
            .await
            .map_err(link)?;
        sources.push(subscriber);
    }
    Ok(((models, trainers, frames, sources), trainer_seen))
}

/// Asks for the followed skill's latest model now and then (`FIRST_MODEL_POLL` until one is
/// accepted, `MODEL_POLL` after) and whenever a trainer appears, until the loop stops.
async fn poll_models(
    session: Session,
    shared: Arc<Shared>,
    follow: Arc<Follow>,
    trainer_seen: Arc<tokio::sync::Notify>,
) {
    let keys = follow.config().keys.clone();
    let mut origin = Origin::Polled;
    while !shared.inputs.shutting_down() {
        let skill = follow.skill();
        let key = keys.model(&skill);
        let limit = follow.config().model_limit;
        if let Some(msg) = fetch_model(&session, &key, &limit, &follow.drops).await {
            follow
                .drops
                .receive(&key, || follow.offer(&shared, &msg, &skill, &key, origin));
        }
        let wait = if follow.has_no_model() {
            FIRST_MODEL_POLL
        } else {
            MODEL_POLL
        };
        // A trainer that appeared (restarted, perhaps on a restored store) or an operator's
        // re-pin: its answer is taken even when lower (WIRE.md, "Model versions").
        origin = tokio::select! {
            _ = tokio::time::sleep(wait) => Origin::Polled,
            _ = trainer_seen.notified() => {
                // Its queryable may be declared just after its token.
                tokio::time::sleep(Duration::from_millis(50)).await;
                Origin::Repinned
            }
            _ = follow.repin.notified() => Origin::Repinned,
        };
    }
}

/// The control queryable: applied in zenoh's callback, replied from a task (so that zenoh's
/// receive thread never waits) with the status once the loop has applied the command.
async fn declare_control(
    session: &Session,
    shared: &Arc<Shared>,
    follow: &Arc<Follow>,
    replies: &Arc<Replies>,
) -> Result<zenoh::query::Queryable<()>, RunError> {
    let handle = tokio::runtime::Handle::current();
    let (s, f, replies) = (Arc::clone(shared), Arc::clone(follow), Arc::clone(replies));
    session
        .declare_queryable(
            follow
                .config()
                .keys
                .reproducer_control(&follow.config().robot),
        )
        .callback(move |query| {
            let key = query.key_expr().as_str().to_string();
            let applied = f.drops.answer(&key, || f.control(&s, &query));
            if matches!(applied, Ok(AfterLoop::NotAddressed)) {
                // Another effector's request: dropping the query finalises it unanswered.
                return;
            }
            let (s, f) = (Arc::clone(&s), Arc::clone(&f));
            replies.spawn(&handle, async move {
                let reply = match applied {
                    Ok(after) => {
                        let deadline = Instant::now() + CONTROL_WAIT;
                        while !after.done(&s) && Instant::now() < deadline {
                            tokio::time::sleep(Duration::from_millis(1)).await;
                        }
                        f.drops.answer(&key, || Ok(f.status(&s)))
                    }
                    Err(e) => Err(e),
                };
                let _ = match reply {
                    Ok(st) => {
                        query
                            .reply(query.key_expr().clone(), payload(&st))
                            .encoding(encoding::<ReproducerStatus>())
                            .await
                    }
                    Err(e) => {
                        query
                            .reply_err(payload(&e))
                            .encoding(encoding::<ErrorReply>())
                            .await
                    }
                };
            });
        })
        .await
        .map_err(link)
}

/// Telemetry and statistics out, retired models freed, drops summed up, until SIGINT,
/// SIGTERM or the loop thread's end.
async fn publish_until_signal(
    session: &Session,
    shared: &Shared,
    follow: &Follow,
    stats_ring: &Ring<LoopStats, 8>,
    rt: &std::thread::JoinHandle<Result<LoopStats, rt::LoopError>>,
    shutdown: &mut Shutdown,
) {
    let (keys, robot) = (&follow.config().keys, &follow.config().robot);
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    // Drops are summed up once a minute when they grew (each reason also logs at most once a
    // second as it happens).
    let (mut reported, mut next_report) = (DropCounts::default(), Instant::now() + MINUTE);
    loop {
        tokio::select! {
            _ = shutdown.signalled() => return,
            _ = tick.tick() => {}
        }
        if rt.is_finished() {
            return;
        }
        drop(shared.retired.take());
        while let Some(change) = shared.transitions.pop() {
            log_transition(&change, follow);
        }
        if Instant::now() >= next_report {
            next_report += MINUTE;
            let now = follow.drops.snapshot();
            if now != reported {
                now.log("inputs dropped so far");
                reported = now;
            }
        }
        // The skill followed now, asked once per batch of records (a SelectSkill may have
        // changed it since a record was made: its model_version tells).
        let mut skill: Option<String> = None;
        while let Some(r) = shared.telemetry.pop() {
            let t = ReproducerTelemetry {
                robot: robot.clone(),
                skill: skill.get_or_insert_with(|| follow.skill()).clone(),
                effector: follow.config().core.effector as u64,
                state: r.state,
                model_version: r.model_version,
                state_seq: r.state_seq,
                t: r.t,
                input: r.input[..r.u_dim].to_vec(),
                attractor: r.attractor[..r.d].to_vec(),
                attractor_cov: r.attractor_cov[..r.d * r.d].to_vec(),
                stiffness: r.stiffness[..r.d * r.d].to_vec(),
                x: r.x[..r.d].to_vec(),
                relevance: r.relevance[..r.p].to_vec(),
                relevance_axes: r.relevance_axes[..r.p * r.d].to_vec(),
                stale_frames: r.stale,
                // The hand's and the attractor's orientation, for a skill with orientation.
                q: if r.orientation { r.q.to_vec() } else { vec![] },
                q_attractor: if r.orientation {
                    r.q_attractor.to_vec()
                } else {
                    vec![]
                },
                orientation_residual: if r.orientation {
                    r.orientation_residual.to_vec()
                } else {
                    vec![]
                },
            };
            let _ = session
                .put(keys.telemetry(robot), payload(&t))
                .encoding(encoding::<ReproducerTelemetry>())
                .await;
        }
        while let Some(s) = stats_ring.pop() {
            let _ = session
                .put(keys.loop_stats(robot), payload(&s))
                .encoding(encoding::<LoopStats>())
                .await;
        }
    }
}

/// One change of lifecycle state, once, with its cause (what the loop's situation was).
fn log_transition(c: &Transition, follow: &Follow) {
    use skillspring_proto::lifecycle::ReproducerState::*;
    let stale = || follow.stale_names(c.stale).join(", ");
    let cause = match (c.from, c.to) {
        (_, Idle) => {
            "no model of the followed skill (none yet, or a SelectSkill dropped the old one)"
                .to_string()
        }
        (Idle, Ready) => format!(
            "model version {} loaded; waiting for a Start",
            c.model_version
        ),
        (_, Ready) => "a new model, not started".to_string(),
        (_, WaitingForFrames) => format!("started; waiting for fresh poses of: {}", stale()),
        (HoldingStale, Running) => "fresh poses again: the motion resumes".to_string(),
        (_, Running) => "started, every frame has a fresh pose".to_string(),
        (_, HoldingStale) => format!("stale frames while running: {}", stale()),
        (_, Stopped) => "an operator's Stop or Reset (see the control request above)".to_string(),
        (_, Done) => "the motion's end reached: the final attractor holds".to_string(),
    };
    tracing::info!(
        robot = %follow.config().robot,
        effector = follow.config().core.effector,
        from = %c.from,
        to = %c.to,
        t = c.t,
        model_version = c.model_version,
        "lifecycle: {cause}"
    );
}

/// The exit line: the loop's figures and every count of what was dropped or refused.
fn log_exit(stats: &LoopStats, shared: &Shared, follow: &Follow) {
    let drops = follow.drops.snapshot();
    let status = follow.status(shared);
    tracing::info!(
        ticks = stats.ticks,
        late = stats.late_ticks,
        tick_errors = status.tick_errors,
        p99_us = stats.latency_p99_us,
        state = %status.state,
        dropped_oversized = drops.oversized,
        dropped_undecodable = drops.undecodable,
        dropped_invalid = drops.invalid,
        dropped_unknown_frames = drops.unknown_frames,
        dropped_panics = drops.panics,
        refused_models = drops.refused_models,
        refused_poses = status.refused_poses,
        refused_in_loop = shared.status.read().frames_refused,
        "stopped"
    );
}
