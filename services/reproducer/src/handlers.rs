//! The zenoh side of the reproducer: model publications and fetches, frame poses and control
//! queries, each turned into what the loop reads (`Shared`). Runs off the loop, under the
//! `guard` of each callback (size limits before decoding, panics caught, drops counted).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use crate::accept::{autostart_starts, ModelBinding};
use crate::core::{Run, Shared, MAX_FRAMES};
use crate::guard::{
    DropCounters, DropReason, Limit, CONTROL_LIMIT, ERROR_REPLY_LIMIT, FRAME_LIMIT, SOURCE_LIMIT,
};
use crate::handover::POSE_WORDS;
use crate::prepare::Binding;
use crate::prepare::{
    loop_stiffness, pose_words, prepare_checked, Arrival, PrepareError, Slots, Target,
};
use skillspring_ingest::sources::PoseSource;
use skillspring_model::offline::stiffness_mismatch;
use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::lifecycle::{on_start, ReproducerState, StartAction};
use skillspring_proto::link::{decode_payload, error_reply};
use skillspring_proto::shm::monotonic_ns;
use skillspring_proto::wire::*;
use zenoh::query::Query;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::config::{Config, SkillBinding};

/// The skill followed now, with what its models and poses are checked against.
struct Following {
    skill: String,
    binding: SkillBinding,
    slots: Slots,
    accept: ModelBinding,
    /// The frame names of the model handed to the loop last, in its order (the bits of the
    /// status's `stale_frames`).
    frame_names: Vec<String>,
}

/// How a model reached the reproducer, which decides whether a lower version is followed
/// (WIRE.md, "Model versions"): publications only move forward, the trainer's answers win.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// A publication on the model key: followed only when newer than the running one.
    Published,
    /// The trainer's answer to the periodic ask for the latest: followed when newer, and
    /// when it has said twice in a row that its latest is older than the running one (a
    /// version it never had, forged or from a store since restored from a backup).
    Polled,
    /// The trainer's answer right after an operator's SelectSkill or Reset, or a trainer that
    /// appeared: followed whenever it differs from the running version, lower ones too.
    Repinned,
}

/// Answers saying the trainer's latest is older than the running version, in a row, after
/// which the trainer's is followed (two polls are 2-4 s apart).
const OLDER_ANSWERS_FOLLOWED: u32 = 2;

/// What the zenoh side keeps to follow a skill, and what it dropped.
pub struct Follow {
    config: Config,
    /// One lock for the followed skill, its slots and binding, so that the subscriber, the
    /// fetch task and a SelectSkill never interleave: an older version cannot replace a newer
    /// one, and a pose is never written for a skill that is no longer followed.
    following: Mutex<Following>,
    version: AtomicU64,
    /// The last refused version, so that the periodic fetch does not refuse it again and again.
    last_refused: AtomicU64,
    /// A model of the followed skill was accepted (only the first one may autostart).
    accepted_any: AtomicBool,
    /// Trainer answers older than the running version, in a row (`Origin::Polled`).
    older_answers: AtomicU64,
    /// Wakes the model poll for an operator's re-pin (SelectSkill, Reset).
    pub repin: tokio::sync::Notify,
    pub drops: DropCounters,
    /// Poses refused on arrival (`prepare::pose_words`).
    refused_poses: AtomicU64,
}

/// What a control reply waits for, so that the status it carries is the one after the command.
pub enum AfterLoop {
    /// The request names another effector: this reproducer does not reply.
    NotAddressed,
    Now,
    /// The loop has applied reset `n`.
    Reset(u64),
    /// The loop's tick count has reached `n`.
    Ticks(u64),
}

impl AfterLoop {
    /// For a command that changes the state: the loop's next two ticks (the tick in flight
    /// may still have seen the old flags), so that the status carries the new state.
    fn next_ticks(shared: &Shared) -> AfterLoop {
        AfterLoop::Ticks(shared.status.ticks() + 2)
    }

    pub fn done(&self, shared: &Shared) -> bool {
        match *self {
            AfterLoop::NotAddressed | AfterLoop::Now => true,
            AfterLoop::Reset(n) => shared.status.reset_applied() >= n,
            AfterLoop::Ticks(n) => shared.status.ticks() >= n,
        }
    }
}

impl Follow {
    pub fn new(config: Config) -> Result<Follow, String> {
        let following = Self::following(&config, &config.skill)?;
        Ok(Follow {
            config,
            following: Mutex::new(following),
            version: 0.into(),
            last_refused: 0.into(),
            accepted_any: false.into(),
            older_answers: 0.into(),
            repin: tokio::sync::Notify::new(),
            drops: DropCounters::default(),
            refused_poses: 0.into(),
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    fn following(config: &Config, skill: &str) -> Result<Following, String> {
        let binding = config.binding(skill);
        let slots = Slots::for_bindings(&binding.frames)
            .map_err(|e| format!("frames of skill `{skill}`: {e}"))?;
        // With variable stiffness the reproducer sets its own gains (bounded by --max-kp).
        let max_kp = config.stiffness.is_none().then_some(config.max_kp);
        let accept = ModelBinding::new(binding.frames.keys().cloned()).with_max_kp(max_kp);
        Ok(Following {
            skill: skill.to_string(),
            binding,
            slots,
            accept,
            frame_names: Vec::new(),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Following> {
        self.following.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The skill followed now.
    pub fn skill(&self) -> String {
        self.lock().skill.clone()
    }

    /// Prepares a model of `key_skill`'s key off the loop and hands it over, if it is newer and
    /// matches the binding (a refusal is counted and logged; the running model runs on); `key`
    /// is where it came from.
    pub fn offer(
        &self,
        shared: &Shared,
        msg: &ModelMessage,
        key_skill: &str,
        key: &str,
        origin: Origin,
    ) {
        let mut guard = self.lock();
        let f = &mut *guard;
        if !self.follows(msg.version, origin) {
            return;
        }
        let target = Target {
            bindings: &f.binding.frames,
            slots: &mut f.slots,
            stiffness: self.config.stiffness,
            input_frame: f.binding.input_frame.as_deref(),
        };
        let prepared = prepare_checked(msg, target, |shape| {
            f.accept.check(&f.skill, key_skill, &msg.skill, shape)
        });
        match prepared {
            Ok((mut p, shape)) => {
                f.accept.accept(&shape);
                f.frame_names.clone_from(&msg.model.frame_names);
                p.generation = shared.inputs.generation();
                self.version.store(msg.version, Ordering::Relaxed);
                drop(shared.models.put(Box::new(p)));
                drop(guard);
                tracing::info!(skill = %msg.skill, version = msg.version, "model handed to the loop");
                let stiffness = loop_stiffness(self.config.stiffness, msg.model.kp, msg.model.kv);
                if let Some(warning) = stiffness_mismatch(&msg.model.settings, stiffness) {
                    tracing::warn!(skill = %msg.skill, version = msg.version, "{warning}");
                }
                let first = !self.accepted_any.swap(true, Ordering::Relaxed);
                let stopped = shared.inputs.operator_stopped();
                if autostart_starts(self.config.autostart, first, stopped) {
                    shared.inputs.set(Run::Autostart);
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

    /// Whether a model of `version` that came by `origin` is to be taken (WIRE.md, "Model
    /// versions"). Called under the lock.
    fn follows(&self, version: u64, origin: Origin) -> bool {
        let running = self.version.load(Ordering::Relaxed);
        if version == self.last_refused.load(Ordering::Relaxed) {
            return false;
        }
        if version > running {
            self.older_answers.store(0, Ordering::Relaxed);
            return true;
        }
        match origin {
            Origin::Published => false,
            Origin::Polled if version == running => {
                self.older_answers.store(0, Ordering::Relaxed);
                false
            }
            Origin::Polled => {
                let older = self.older_answers.fetch_add(1, Ordering::Relaxed) + 1;
                let follow = older >= u64::from(OLDER_ANSWERS_FOLLOWED);
                if follow {
                    tracing::warn!(
                        running,
                        trainer = version,
                        "the trainer's latest model is older than the running one ({older} answers in a row): following the trainer's (the running version was never its own, or its store was restored)"
                    );
                    self.older_answers.store(0, Ordering::Relaxed);
                }
                follow
            }
            Origin::Repinned => {
                if version != running {
                    tracing::info!(
                        running,
                        trainer = version,
                        "re-pinned to the trainer's latest model"
                    );
                }
                version != running
            }
        }
    }

    /// A model publication: only the followed skill's is read, and only within the limit.
    pub fn receive_model(&self, shared: &Shared, keys: &Keys, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let skill = self.skill();
        if key != keys.model(&skill) {
            return;
        }
        let limit = &self.config.model_limit;
        let Ok(()) = self.drops.check_payload(key, limit, Some(sample.payload())) else {
            return;
        };
        match decode_payload::<ModelMessage>(Some(sample.encoding()), Some(sample.payload())) {
            Ok(msg) => self.offer(shared, &msg, &skill, key, Origin::Published),
            Err(e) => self.drops.count(DropReason::Undecodable, key, e),
        }
    }

    /// A decoded pose checked (its capture time against the clocks, now) and in a slot's
    /// words. Called under the lock, so that no SelectSkill comes between the generation read
    /// here and the slot write.
    fn slot_words(&self, shared: &Shared, pose: &FramePose) -> Result<[f64; POSE_WORDS], String> {
        let arrival = Arrival {
            monotonic_ns: monotonic_ns(),
            unix_ns: unix_ns(),
            clock_tolerance_ns: self.config.clock_tolerance_ns,
            generation: shared.inputs.generation(),
        };
        pose_words(pose, &arrival)
    }

    /// A pose that [`Follow::slot_words`] refused: counted in the stats and the drop log.
    fn refuse_pose(&self, key: &str, why: String) {
        self.refused_poses.fetch_add(1, Ordering::Relaxed);
        self.drops.count(DropReason::Invalid, key, why);
    }

    /// A pose publication on `<prefix>/frames/<skill>/<name>`: the followed skill's only,
    /// within the limit, decoded, checked (capture time included), then into the slot of frame
    /// `name` if this reproducer follows that frame.
    pub fn receive_frame(&self, shared: &Shared, sample: &Sample) {
        let key = sample.key_expr().as_str();
        // The subscription's last two chunks (`*/*`) are the skill and the frame.
        let mut chunks = key.rsplitn(3, '/');
        let (Some(name), Some(skill)) = (chunks.next(), chunks.next()) else {
            return;
        };
        // One lock for the whole pose: the skill compared without a copy, and no SelectSkill
        // between the check and the slot write.
        let f = self.lock();
        if f.skill != skill {
            // Another skill's frames (another robot's, or before a SelectSkill): not ours.
            return;
        }
        if let Err(e) = FRAME_LIMIT.check_payload(Some(sample.payload())) {
            drop(f);
            return self.drops.count(DropReason::Oversized, key, e);
        }
        let pose =
            match decode_payload::<FramePose>(Some(sample.encoding()), Some(sample.payload())) {
                Ok(p) => p,
                Err(e) => {
                    drop(f);
                    return self.drops.count(DropReason::Undecodable, key, e);
                }
            };
        let words = match self.slot_words(shared, &pose) {
            Ok(w) => w,
            Err(e) => {
                drop(f);
                return self.refuse_pose(key, e);
            }
        };
        // A frame bound to a source reads that source only, not the skill's frame key.
        let from_key = !matches!(f.binding.frames.get(name), Some(Binding::Source(_)));
        if let Some(slot) = f.slots.accept(name).filter(|_| from_key) {
            // Under the lock: a pose slot takes one writer at a time.
            return shared.poses[slot].write(&words);
        }
        drop(f);
        self.drops.count(
            DropReason::UnknownFrame,
            key,
            format_args!("`{name}` is not a frame this reproducer follows (a stream binding or a streamed frame of the current model)"),
        );
    }

    /// A sample of a bound pose source: within the limit, read as the source reads it (a
    /// `FramePose`, or a ROS 2 message), checked like a frame pose, then into the slot of every
    /// frame of the followed skill bound to that source.
    pub fn receive_source(&self, shared: &Shared, source: &PoseSource, sample: &Sample) {
        let key = sample.key_expr().as_str();
        if let Err(e) = SOURCE_LIMIT.check_payload(Some(sample.payload())) {
            return self.drops.count(DropReason::Oversized, key, e);
        }
        let payload = sample.payload().to_bytes();
        let encoding = sample.encoding().to_string();
        let pose = match source.decode(key, &encoding, &payload) {
            Ok(Some(p)) => p,
            // A TF tree without the child frame this time: nothing of ours.
            Ok(None) => return,
            Err(e) => return self.drops.count(DropReason::Undecodable, key, e),
        };
        let f = self.lock();
        let words = match self.slot_words(shared, &pose) {
            Ok(w) => w,
            Err(e) => {
                drop(f);
                return self.refuse_pose(key, e);
            }
        };
        let bound = |b: &Binding| matches!(b, Binding::Source(s) if s == source);
        for (name, _) in f.binding.frames.iter().filter(|(_, b)| bound(b)) {
            if let Some(slot) = f.slots.accept(name) {
                // Under the lock: a pose slot takes one writer at a time.
                shared.poses[slot].write(&words);
            }
        }
    }

    /// Applies one control query and says what its reply must wait for in the loop.
    pub fn control(&self, shared: &Shared, query: &Query) -> Result<AfterLoop, ErrorReply> {
        let key = query.key_expr().as_str();
        self.drops
            .check_payload(key, &CONTROL_LIMIT, query.payload())?;
        let c = decode_payload::<ReproducerControl>(query.encoding(), query.payload()).map_err(
            |e| {
                self.drops.count(DropReason::Undecodable, key, &e);
                error_reply(ErrorCode::BadRequest, e.to_string())
            },
        )?;
        if !c.addresses(self.config.core.effector as u64) {
            return Ok(AfterLoop::NotAddressed);
        }
        let state = shared.status.read().state;
        if c.command != ControlCommand::Status {
            self.log_request(&c, state);
        }
        self.apply(shared, &c, state)
    }

    /// Logs a request that changes something, with who asked: the sender's word (WIRE.md),
    /// logged, never trusted.
    fn log_request(&self, c: &ReproducerControl, state: ReproducerState) {
        let requester = if c.requester.is_empty() {
            "unnamed"
        } else {
            c.requester.as_str()
        };
        tracing::info!(
            robot = %self.config.robot,
            effector = self.config.core.effector,
            command = ?c.command,
            state = %state,
            requester,
            "control request"
        );
    }

    /// Applies an addressed control request, the loop in `state`.
    fn apply(
        &self,
        shared: &Shared,
        c: &ReproducerControl,
        state: ReproducerState,
    ) -> Result<AfterLoop, ErrorReply> {
        let bad = |m: String| error_reply(ErrorCode::BadRequest, m);
        let after_ticks = || AfterLoop::next_ticks(shared);
        match c.command {
            ControlCommand::Start => self.start(shared, state),
            ControlCommand::Stop => {
                // Sticks: a new model does not start the robot again (`autostart_starts`).
                shared.inputs.set(Run::Stop);
                Ok(after_ticks())
            }
            ControlCommand::Reset => {
                shared.inputs.set(Run::Stop);
                // The trainer is asked again, and its answer taken even when lower.
                self.repin.notify_one();
                Ok(AfterLoop::Reset(shared.inputs.request_reset()))
            }
            ControlCommand::SetTimeScale
                if c.time_scale.is_finite() && (0.0..=100.0).contains(&c.time_scale) =>
            {
                shared.inputs.set_time_scale(c.time_scale);
                Ok(AfterLoop::Now)
            }
            ControlCommand::SetTimeScale => Err(bad(format!(
                "time_scale must be in [0, 100], got {}",
                c.time_scale
            ))),
            ControlCommand::SelectSkill => {
                check_name("skill", &c.skill).map_err(|e| bad(e.to_string()))?;
                self.select(shared, &c.skill).map_err(bad)?;
                self.repin.notify_one();
                Ok(after_ticks())
            }
            ControlCommand::Status => Ok(AfterLoop::Now),
        }
    }

    /// A Start, as `lifecycle::on_start` says for `state`: refused without a model, a replay
    /// from the motion's start after its end.
    fn start(&self, shared: &Shared, state: ReproducerState) -> Result<AfterLoop, ErrorReply> {
        // No model handed over yet (the loop's state may lag the hand-over by a tick).
        let state = if self.has_no_model() {
            ReproducerState::Idle
        } else {
            state
        };
        let action = on_start(state).map_err(|why| {
            let effector = self.config.core.effector;
            tracing::info!(robot = %self.config.robot, effector, "Start refused: {why}");
            error_reply(ErrorCode::Conflict, why)
        })?;
        shared.inputs.set(Run::Start);
        if action == StartAction::Replay {
            return Ok(AfterLoop::Reset(shared.inputs.request_reset()));
        }
        Ok(AfterLoop::next_ticks(shared))
    }

    /// Follows `skill` from now on: the loop holds, drops the old skill's model and goes back to
    /// the motion's start; the new skill's first model starts with a Start (or `--autostart`,
    /// unless an operator's Stop is in force). Its frames are bound as configured for it.
    fn select(&self, shared: &Shared, skill: &str) -> Result<(), String> {
        let mut f = self.lock();
        let next = Self::following(&self.config, skill)?;
        shared.inputs.set(Run::Hold);
        *f = next;
        self.version.store(0, Ordering::Relaxed);
        self.last_refused.store(0, Ordering::Relaxed);
        self.older_answers.store(0, Ordering::Relaxed);
        self.accepted_any.store(false, Ordering::Relaxed);
        // Under the lock: no pose or model of the old skill is written after this.
        shared.inputs.select();
        tracing::info!(skill, "following a new skill");
        Ok(())
    }

    /// The status as the loop last published it.
    pub fn status(&self, shared: &Shared) -> ReproducerStatus {
        let now = shared.status.read();
        let stale_frames = now.stale;
        let (skill, stale) = {
            let f = self.lock();
            (
                f.skill.clone(),
                stale_by_name(stale_frames, &f.frame_names, shared),
            )
        };
        ReproducerStatus {
            robot: self.config.robot.clone(),
            skill,
            state: now.state,
            model_version: now.version,
            running: shared.inputs.running(),
            t: now.t,
            time_scale: shared.inputs.time_scale(),
            ticks: now.ticks,
            stale_frames,
            stale,
            effector: self.config.core.effector as u64,
            refused_models: self.drops.snapshot().refused_models,
            refused_poses: self.refused_poses.load(Ordering::Relaxed) + now.frames_refused,
            tick_errors: now.tick_errors,
        }
    }

    /// The names of the frames of bits `mask` in the model handed to the loop last.
    pub fn stale_names(&self, mask: u64) -> Vec<String> {
        let f = self.lock();
        let n = f.frame_names.len();
        marked(mask, n).map(|j| f.frame_names[j].clone()).collect()
    }

    /// Whether no model of the followed skill was accepted yet.
    pub fn has_no_model(&self) -> bool {
        self.version.load(Ordering::Relaxed) == 0
    }
}

/// The frames j < `n` whose bit is set in `mask` (the status's `stale_frames`).
fn marked(mask: u64, n: usize) -> impl Iterator<Item = usize> {
    (0..n.min(64)).filter(move |j| mask & (1 << j) != 0)
}

/// The frames of bits `stale_frames` by name, with the age of their latest good pose.
fn stale_by_name(stale_frames: u64, names: &[String], shared: &Shared) -> Vec<StaleFrame> {
    let now = monotonic_ns();
    marked(stale_frames, names.len().min(MAX_FRAMES))
        .map(|j| {
            let posed = shared.status.posed_ns(j);
            StaleFrame {
                name: names[j].clone(),
                age_s: (posed != 0).then(|| now.saturating_sub(posed) as f64 / 1e9),
            }
        })
        .collect()
}

/// Asks for the latest model once; the first reply is read only within `limit`.
pub async fn fetch_model(
    session: &Session,
    key: &str,
    limit: &Limit,
    drops: &DropCounters,
) -> Option<ModelMessage> {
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
            drops
                .check_payload(key, limit, Some(sample.payload()))
                .ok()?;
            decode_payload(Some(sample.encoding()), Some(sample.payload()))
                .map_err(|e| drops.count(DropReason::Undecodable, key, e))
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
