//! `skillspring-reproducer`: follows a skill's model and frames over zenoh and runs the 1 kHz
//! command loop for a robot over iceoryx2. Layout: flags -> zenoh session (model, frames,
//! control, telemetry) -> the real-time thread (`rt`), joined through `handover`. Every zenoh
//! callback runs under `guard` (size limits before decoding, panics caught, drops counted).

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::Parser;
use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::link::{decode_payload, encoding, error_reply, payload, Endpoints};
use skillspring_proto::shm::monotonic_ns;
use skillspring_proto::wire::*;
use skillspring_reproducer::accept::{autostart_starts, ModelBinding};
use skillspring_reproducer::core::{CoreConfig, Shared};
use skillspring_reproducer::guard::{
    model_limit, DropCounters, DropCounts, DropReason, Limit, CONTROL_LIMIT,
    DEFAULT_MAX_MODEL_BYTES, ERROR_REPLY_LIMIT, FRAME_LIMIT,
};
use skillspring_reproducer::handover::Ring;
use skillspring_reproducer::prepare::{pose_words, prepare_checked, Binding, PrepareError, Slots};
use skillspring_reproducer::rt::{self, LoopConfig};
use zenoh::query::Query;
use zenoh::sample::Sample;
use zenoh::Session;

#[derive(Parser, Debug)]
#[command(
    name = "skillspring-reproducer",
    version,
    about = "The skillspring reproducer: follows a skill's model and frames over zenoh and turns every robot state from the joint-control process into a command (iceoryx2, 1 kHz).",
    after_help = "Frame bindings (--frame NAME=SOURCE): stream (default: poses on <prefix>/frames/<skill>/<NAME>), effector:N (the robot's effector N as a frame), fixed:X,Y,Z (identity rotation at X,Y,Z); poses of other frame names are dropped.\nA model is accepted only if it matches the binding: the followed skill (key and message), the D and input kind of the first accepted model, and frame names that are bound (a --frame flag, or a frame of the first accepted model); a refused model is logged and counted, and the running one runs on. The latest model is asked for every 2 s.\nInputs over their size limit (a frame pose 1 KiB, a control query 4 KiB, a model --max-model-bytes) are dropped unread; drops are counted and logged at most once a second per reason, and summed up at exit.\nKeys and messages: proto/WIRE.md. Logs: RUST_LOG. Stops on SIGINT/SIGTERM and prints its loop statistics as JSON."
)]
struct Args {
    /// Robot id: names the iceoryx2 services and the control and telemetry keys.
    #[arg(long, default_value = "robot")]
    robot: String,
    /// The skill to follow (its latest model, then every new version).
    #[arg(long)]
    skill: String,
    /// The effector this skill drives.
    #[arg(long, default_value_t = 0)]
    effector: usize,
    /// Where each of the model's frames comes from (repeatable), e.g. `goal=stream`, `other=effector:1`, `torso=fixed:0,0,0.4`.
    #[arg(long = "frame")]
    frames: Vec<String>,
    /// For task-variable models: the frame whose position is the input.
    #[arg(long)]
    input_frame: Option<String>,
    /// Start the skill when its first model is accepted (otherwise wait for a Start control);
    /// never after an operator's Stop, which only a Start leaves.
    #[arg(long)]
    autostart: bool,
    /// Variable stiffness in [KP_MIN, KP_MAX] instead of the model's constant gains.
    #[arg(long, num_args = 2, value_names = ["KP_MIN", "KP_MAX"])]
    variable_stiffness: Option<Vec<f64>>,
    /// A streamed frame older than this is flagged stale (ms).
    #[arg(long, default_value_t = 200.0)]
    max_frame_age_ms: f64,
    /// Telemetry rate (Hz), downsampled from the loop.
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
    /// zenoh endpoint to connect to (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// zenoh endpoint to listen on (repeatable); default an ephemeral loopback port, so that
    /// peers that learn of it through gossip (frame publishers, clients) connect directly.
    #[arg(long)]
    listen: Vec<String>,
    /// zenoh mode: peer (default) or client.
    #[arg(long)]
    mode: Option<String>,
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    #[arg(long, default_value = "skill")]
    prefix: String,
    /// Write the final loop statistics (JSON) here at exit.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Largest model (bytes) decoded from a publication or a reply; a larger one is dropped
    /// unread.
    #[arg(long, default_value_t = DEFAULT_MAX_MODEL_BYTES)]
    max_model_bytes: usize,
}

fn parse_binding(s: &str) -> Result<(String, Binding), String> {
    let (name, source) = s
        .split_once('=')
        .ok_or_else(|| format!("--frame {s}: expected NAME=SOURCE"))?;
    let binding = if source == "stream" {
        Binding::Stream
    } else if let Some(e) = source.strip_prefix("effector:") {
        Binding::Effector(
            e.parse()
                .map_err(|_| format!("--frame {s}: effector index"))?,
        )
    } else if let Some(xyz) = source.strip_prefix("fixed:") {
        let v: Vec<f64> = xyz
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("--frame {s}: fixed:X,Y,Z"))?;
        let mut b = [0.0; 3];
        if v.is_empty() || v.len() > 3 {
            return Err(format!("--frame {s}: fixed:X,Y,Z"));
        }
        b[..v.len()].copy_from_slice(&v);
        Binding::Fixed {
            a: skillspring_reproducer::prepare::identity(),
            b,
        }
    } else {
        return Err(format!(
            "--frame {s}: source must be stream, effector:N or fixed:X,Y,Z"
        ));
    };
    Ok((name.to_string(), binding))
}

fn main() -> ExitCode {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    skillspring_reproducer::guard::quiet_caught_panics();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    match runtime.block_on(run(args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// What the zenoh side keeps to follow a skill, and what it dropped.
struct Follow {
    bindings: HashMap<String, Binding>,
    slots: Mutex<Slots>,
    stiffness: Option<(f64, f64)>,
    input_frame: Option<String>,
    skill: Mutex<String>,
    version: AtomicU64,
    /// What a model must match (`accept`); locked under `slots`.
    binding: Mutex<ModelBinding>,
    /// The last refused version, so that the periodic fetch does not refuse it again and again.
    last_refused: AtomicU64,
    /// A model was accepted (only the first one may autostart).
    accepted_any: AtomicBool,
    /// An operator's Stop or Reset, until a Start.
    operator_stopped: AtomicBool,
    autostart: bool,
    model_limit: Limit,
    drops: DropCounters,
}

impl Follow {
    /// Prepares a model of `key_skill`'s key off the loop and hands it over, if it is newer and
    /// matches the binding (a refusal is counted and logged; the running model runs on); `key`
    /// is where it came from.
    fn offer(&self, shared: &Shared, msg: &ModelMessage, key_skill: &str, key: &str) {
        // Checked and prepared under the slots lock, so that the subscriber and the fetch task
        // never interleave: an older version cannot replace a newer one.
        let mut slots = self.slots.lock().unwrap_or_else(|p| p.into_inner());
        let mut binding = self.binding.lock().unwrap_or_else(|p| p.into_inner());
        let followed = self.skill.lock().unwrap_or_else(|p| p.into_inner()).clone();
        if msg.version <= self.version.load(Ordering::Relaxed)
            || msg.version == self.last_refused.load(Ordering::Relaxed)
        {
            return;
        }
        let prepared = prepare_checked(
            msg,
            &self.bindings,
            &mut slots,
            self.stiffness,
            self.input_frame.as_deref(),
            |shape| binding.check(&followed, key_skill, &msg.skill, shape),
        );
        match prepared {
            Ok((p, shape)) => {
                binding.accept(&shape);
                self.version.store(msg.version, Ordering::Relaxed);
                drop(shared.models.put(Box::new(p)));
                drop((binding, slots));
                tracing::info!(skill = %msg.skill, version = msg.version, "model handed to the loop");
                let first = !self.accepted_any.swap(true, Ordering::Relaxed);
                let stopped = self.operator_stopped.load(Ordering::Relaxed);
                if autostart_starts(self.autostart, first, stopped) {
                    shared.running.store(true, Ordering::Relaxed);
                }
            }
            Err(e @ PrepareError::Refused { .. }) => {
                self.last_refused.store(msg.version, Ordering::Relaxed);
                self.drops.count(DropReason::RefusedModel, key, e)
            }
            Err(e) => self.drops.count(
                DropReason::Invalid,
                key,
                format_args!("model of {} refused: {e}", msg.skill),
            ),
        }
    }

    /// A model publication: only the followed skill's is read, and only within the limit.
    fn receive_model(&self, shared: &Shared, keys: &Keys, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let skill = self.skill.lock().unwrap_or_else(|p| p.into_inner()).clone();
        if key != keys.model(&skill) {
            return;
        }
        if let Err(e) = self.model_limit.check_payload(Some(sample.payload())) {
            return self.drops.count(DropReason::Oversized, key, e);
        }
        match decode_payload::<ModelMessage>(Some(sample.encoding()), Some(sample.payload())) {
            Ok(msg) => self.offer(shared, &msg, &skill, key),
            Err(e) => self.drops.count(DropReason::Undecodable, key, e),
        }
    }

    /// A pose publication on `<prefix>/frames/<skill>/<name>`: within the limit, decoded,
    /// checked, then into the slot of frame `name` if this reproducer follows that frame.
    fn receive_frame(&self, shared: &Shared, sample: &Sample) {
        let key = sample.key_expr().as_str();
        // The subscription's last chunk (`*`) is the frame's name.
        let Some((_, name)) = key.rsplit_once('/') else {
            return;
        };
        if let Err(e) = FRAME_LIMIT.check_payload(Some(sample.payload())) {
            return self.drops.count(DropReason::Oversized, key, e);
        }
        let pose =
            match decode_payload::<FramePose>(Some(sample.encoding()), Some(sample.payload())) {
                Ok(p) => p,
                Err(e) => return self.drops.count(DropReason::Undecodable, key, e),
            };
        let words = match pose_words(&pose, monotonic_ns()) {
            Ok(w) => w,
            Err(e) => return self.drops.count(DropReason::Invalid, key, e),
        };
        let slots = self.slots.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(slot) = slots.accept(name) {
            // Under the lock: a pose slot takes one writer at a time.
            return shared.poses[slot].write(&words);
        }
        drop(slots);
        self.drops.count(
            DropReason::UnknownFrame,
            key,
            format_args!("`{name}` is not a frame this reproducer follows (a --frame NAME=stream binding or a streamed frame of the current model)"),
        );
    }

    /// Applies one control query and says what its reply must wait for in the loop.
    fn control(&self, shared: &Shared, query: &Query) -> Result<AfterLoop, ErrorReply> {
        let key = query.key_expr().as_str();
        if let Err(e) = CONTROL_LIMIT.check_payload(query.payload()) {
            self.drops.count(DropReason::Oversized, key, &e);
            return Err(e.into());
        }
        let c = decode_payload::<ReproducerControl>(query.encoding(), query.payload()).map_err(
            |e| {
                self.drops.count(DropReason::Undecodable, key, &e);
                error_reply(ErrorCode::BadRequest, e.to_string())
            },
        )?;
        match c.command {
            ControlCommand::Start => {
                self.operator_stopped.store(false, Ordering::Relaxed);
                shared.running.store(true, Ordering::Relaxed)
            }
            ControlCommand::Stop => {
                // Sticks: a new model does not start the robot again (`autostart_starts`).
                self.operator_stopped.store(true, Ordering::Relaxed);
                shared.running.store(false, Ordering::Relaxed);
                // The tick in flight may still count its period: reply after the next two.
                let ticks = shared.status_ticks.load(Ordering::Relaxed);
                return Ok(AfterLoop::Ticks(ticks + 2));
            }
            ControlCommand::Reset => {
                self.operator_stopped.store(true, Ordering::Relaxed);
                shared.running.store(false, Ordering::Relaxed);
                return Ok(AfterLoop::Reset(
                    shared.reset.fetch_add(1, Ordering::Relaxed) + 1,
                ));
            }
            ControlCommand::SetTimeScale
                if c.time_scale.is_finite() && c.time_scale >= 0.0 && c.time_scale <= 100.0 =>
            {
                shared
                    .time_scale
                    .store(c.time_scale.to_bits(), Ordering::Relaxed)
            }
            ControlCommand::SetTimeScale => {
                return Err(error_reply(
                    ErrorCode::BadRequest,
                    format!("time_scale must be in [0, 100], got {}", c.time_scale),
                ))
            }
            ControlCommand::SelectSkill => {
                check_name("skill", &c.skill)
                    .map_err(|e| error_reply(ErrorCode::BadRequest, e.to_string()))?;
                let _slots = self.slots.lock().unwrap_or_else(|p| p.into_inner());
                *self.skill.lock().unwrap_or_else(|p| p.into_inner()) = c.skill.clone();
                self.binding
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .forget_models();
                self.version.store(0, Ordering::Relaxed);
                self.last_refused.store(0, Ordering::Relaxed);
            }
            ControlCommand::Status => {}
        }
        Ok(AfterLoop::Now)
    }
}

/// What a control reply waits for, so that the status it carries is the one after the command.
enum AfterLoop {
    Now,
    /// The loop has applied reset `n`.
    Reset(u64),
    /// The loop's tick count has reached `n`.
    Ticks(u64),
}

/// Asks for the latest model once; the first reply is read only within the limit.
async fn fetch_model(session: &Session, key: &str, follow: &Follow) -> Option<ModelMessage> {
    let replies = match session.get(key).timeout(Duration::from_secs(2)).await {
        Ok(r) => r,
        Err(e) => {
            tracing::debug!("no model yet: {e}");
            return None;
        }
    };
    let Ok(reply) = replies.recv_async().await else {
        tracing::debug!("no model yet: no reply on {key}");
        return None;
    };
    match reply.result() {
        Ok(sample) => {
            if let Err(e) = follow.model_limit.check_payload(Some(sample.payload())) {
                follow.drops.count(DropReason::Oversized, key, e);
                return None;
            }
            decode_payload(Some(sample.encoding()), Some(sample.payload()))
                .map_err(|e| follow.drops.count(DropReason::Undecodable, key, e))
                .ok()
        }
        Err(err) => {
            let why = ERROR_REPLY_LIMIT
                .check_payload(Some(err.payload()))
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    decode_payload::<ErrorReply>(Some(err.encoding()), Some(err.payload()))
                        .map(|r| r.message)
                        .map_err(|e| e.to_string())
                });
            tracing::debug!("no model yet: {}", why.unwrap_or_else(|e| e));
            None
        }
    }
}

const MINUTE: Duration = Duration::from_secs(60);
/// How often the latest model is asked for until one is accepted, and after (each query is
/// bounded by its 2 s timeout and the model size limit).
const FIRST_MODEL_POLL: Duration = Duration::from_millis(500);
const MODEL_POLL: Duration = Duration::from_secs(2);

async fn run(args: Args) -> Result<(), String> {
    check_name("robot", &args.robot).map_err(|e| e.to_string())?;
    check_name("skill", &args.skill).map_err(|e| e.to_string())?;
    let keys = Keys::new(&args.prefix).map_err(|e| e.to_string())?;
    let bindings: HashMap<String, Binding> = args
        .frames
        .iter()
        .map(|s| parse_binding(s))
        .collect::<Result<_, _>>()?;
    let slots = Slots::for_bindings(&bindings).map_err(|e| format!("--frame: {e}"))?;
    let binding = ModelBinding::new(bindings.keys().cloned());
    if args.max_model_bytes == 0 {
        return Err("--max-model-bytes must be at least 1".into());
    }
    if !(100..=1_000_000).contains(&args.period_us) {
        return Err(format!(
            "--period-us must be 100..=1000000 (the joint side's period), got {}",
            args.period_us
        ));
    }
    let stiffness = match args.variable_stiffness.as_deref() {
        Some([lo, hi]) if *lo > 0.0 && lo <= hi => Some((*lo, *hi)),
        Some(_) => return Err("--variable-stiffness needs 0 < KP_MIN <= KP_MAX".into()),
        None => None,
    };
    let connect = if args.connect.is_empty() && args.zenoh_config.is_none() {
        vec!["tcp/127.0.0.1:7447".to_string()]
    } else {
        args.connect.clone()
    };
    let listen = if args.listen.is_empty() && args.zenoh_config.is_none() {
        vec!["tcp/127.0.0.1:0".to_string()]
    } else {
        args.listen.clone()
    };
    let session = Endpoints {
        mode: Some(args.mode.clone().unwrap_or_else(|| "peer".into())),
        listen,
        connect,
        config_file: args.zenoh_config.clone(),
    }
    .open()
    .await
    .map_err(|e| e.to_string())?;

    let shared = Arc::new(Shared::default());
    let follow = Arc::new(Follow {
        bindings,
        slots: Mutex::new(slots),
        stiffness,
        input_frame: args.input_frame.clone(),
        skill: Mutex::new(args.skill.clone()),
        version: 0.into(),
        binding: Mutex::new(binding),
        last_refused: 0.into(),
        accepted_any: false.into(),
        operator_stopped: false.into(),
        autostart: args.autostart,
        model_limit: model_limit(args.max_model_bytes),
        drops: DropCounters::default(),
    });
    // Replies are sent from tasks, so that zenoh's receive thread never waits.
    let handle = tokio::runtime::Handle::current();

    // Every new model of the skill, and the latest one asked for now and then every
    // `MODEL_POLL` (a model published while the link was down is picked up when it returns).
    let (s2, f2, k2) = (Arc::clone(&shared), Arc::clone(&follow), keys.clone());
    let _models = session
        .declare_subscriber(keys.models_all())
        .callback(move |sample| {
            f2.drops.receive(sample.key_expr().as_str(), || {
                f2.receive_model(&s2, &k2, &sample)
            })
        })
        .await
        .map_err(|e| e.to_string())?;
    {
        let (session, keys, shared, follow) = (
            session.clone(),
            keys.clone(),
            Arc::clone(&shared),
            Arc::clone(&follow),
        );
        tokio::spawn(async move {
            while !shared.stop.load(Ordering::Relaxed) {
                let skill = follow
                    .skill
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .clone();
                let key = keys.model(&skill);
                if let Some(msg) = fetch_model(&session, &key, &follow).await {
                    follow
                        .drops
                        .receive(&key, || follow.offer(&shared, &msg, &skill, &key));
                }
                let first_model = follow.version.load(Ordering::Relaxed) == 0;
                tokio::time::sleep(if first_model {
                    FIRST_MODEL_POLL
                } else {
                    MODEL_POLL
                })
                .await;
            }
        });
    }
    // Frame streams: latest pose wins, into the frame's slot.
    let (s3, f3) = (Arc::clone(&shared), Arc::clone(&follow));
    let _frames = session
        .declare_subscriber(format!("{}/frames/{}/*", keys.prefix(), args.skill))
        .callback(move |sample| {
            f3.drops.receive(sample.key_expr().as_str(), || {
                f3.receive_frame(&s3, &sample)
            })
        })
        .await
        .map_err(|e| e.to_string())?;

    // Control queries.
    let (s4, f4, robot) = (Arc::clone(&shared), Arc::clone(&follow), args.robot.clone());
    let status = Arc::new(move |s: &Shared, f: &Follow| ReproducerStatus {
        robot: robot.clone(),
        skill: f.skill.lock().unwrap_or_else(|p| p.into_inner()).clone(),
        model_version: s.status_version.load(Ordering::Relaxed),
        running: s.running.load(Ordering::Relaxed),
        t: f64::from_bits(s.status_t.load(Ordering::Relaxed)),
        time_scale: f64::from_bits(s.time_scale.load(Ordering::Relaxed)),
        ticks: s.status_ticks.load(Ordering::Relaxed),
        stale_frames: s.status_stale.load(Ordering::Relaxed),
    });
    let _control = session
        .declare_queryable(keys.reproducer_control(&args.robot))
        .callback(move |query| {
            let key = query.key_expr().as_str().to_string();
            let applied = f4.drops.answer(&key, || f4.control(&s4, &query));
            let (s, f, status) = (Arc::clone(&s4), Arc::clone(&f4), Arc::clone(&status));
            handle.spawn(async move {
                let reply = match applied {
                    Ok(after) => {
                        // Reply with the status after the command: the loop applies it at its
                        // next ticks (bounded wait: without a joint side there are no ticks).
                        let deadline = Instant::now() + Duration::from_millis(100);
                        let done = || match after {
                            AfterLoop::Now => true,
                            AfterLoop::Reset(n) => s.reset_applied.load(Ordering::Acquire) >= n,
                            AfterLoop::Ticks(n) => s.status_ticks.load(Ordering::Relaxed) >= n,
                        };
                        while !done() && Instant::now() < deadline {
                            tokio::time::sleep(Duration::from_millis(1)).await;
                        }
                        f.drops.answer(&key, || Ok(status(&s, &f)))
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
        .map_err(|e| e.to_string())?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("reproducer", &args.robot))
        .await
        .map_err(|e| e.to_string())?;

    // The real-time thread.
    let stats_ring: Arc<Ring<LoopStats, 8>> = Arc::new(Ring::new(LoopStats::default()));
    let every = (1000.0 / args.telemetry_hz.clamp(0.1, 1000.0))
        .round()
        .max(1.0) as u64;
    let config = LoopConfig {
        robot: args.robot.clone(),
        iox_prefix: args.iox_prefix.clone(),
        spin: args.spin,
        core: CoreConfig {
            effector: args.effector,
            period_ns: args.period_us * 1000,
            max_frame_age_ns: (args.max_frame_age_ms * 1e6) as u64,
            telemetry_every: every,
        },
    };
    let (s5, r5) = (Arc::clone(&shared), Arc::clone(&stats_ring));
    let rt = std::thread::Builder::new()
        .name("rt-loop".into())
        .spawn(move || {
            rt::run(
                s5,
                config,
                || {},
                |s| {
                    r5.push(s);
                },
            )
        })
        .map_err(|e| e.to_string())?;
    tracing::info!(robot = %args.robot, skill = %args.skill, "reproducer running");

    // Telemetry and statistics out, retired models freed, until a signal.
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        .map_err(|e| e.to_string())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| e.to_string())?;
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    // Drops are summed up once a minute when they grew (each reason also logs at most once a
    // second as it happens).
    let (mut reported, mut next_report) = (DropCounts::default(), Instant::now() + MINUTE);
    loop {
        tokio::select! {
            _ = sigint.recv() => break,
            _ = sigterm.recv() => break,
            _ = tick.tick() => {}
        }
        if rt.is_finished() {
            break;
        }
        drop(shared.retired.take());
        if Instant::now() >= next_report {
            next_report += MINUTE;
            let now = follow.drops.snapshot();
            if now != reported {
                now.log("inputs dropped so far");
                reported = now;
            }
        }
        while let Some(r) = shared.telemetry.pop() {
            let t = ReproducerTelemetry {
                robot: args.robot.clone(),
                model_version: r.model_version,
                state_seq: r.state_seq,
                t: r.t,
                input: r.input[..r.u_dim].to_vec(),
                attractor: r.attractor[..r.d].to_vec(),
                attractor_cov: r.attractor_cov[..r.d * r.d].to_vec(),
                stiffness: r.stiffness[..r.d * r.d].to_vec(),
                x: r.x[..r.d].to_vec(),
                relevance: r.relevance[..r.p].to_vec(),
                stale_frames: r.stale,
            };
            let _ = session
                .put(keys.telemetry(&args.robot), payload(&t))
                .encoding(encoding::<ReproducerTelemetry>())
                .await;
        }
        while let Some(s) = stats_ring.pop() {
            let _ = session
                .put(keys.loop_stats(&args.robot), payload(&s))
                .encoding(encoding::<LoopStats>())
                .await;
        }
    }
    shared.stop.store(true, Ordering::Relaxed);
    let result = rt
        .join()
        .map_err(|_| "the loop thread panicked".to_string())?;
    let stats = result.map_err(|e| e.to_string())?;
    let json = serde_json::to_string(&stats).expect("plain data");
    println!("{json}");
    if let Some(path) = &args.stats {
        std::fs::write(path, &json).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let drops = follow.drops.snapshot();
    tracing::info!(
        ticks = stats.ticks,
        late = stats.late_ticks,
        tick_errors = shared.tick_errors.load(Ordering::Relaxed),
        p99_us = stats.latency_p99_us,
        dropped_oversized = drops.oversized,
        dropped_undecodable = drops.undecodable,
        dropped_invalid = drops.invalid,
        dropped_unknown_frames = drops.unknown_frames,
        dropped_panics = drops.panics,
        refused_models = drops.refused_models,
        refused_in_loop = shared.frames_refused.load(Ordering::Relaxed),
        "stopped"
    );
    let _ = session.close().await;
    Ok(())
}
