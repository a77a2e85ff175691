//! Training jobs: a registry, a queue and a pool of worker threads that run EM off the async
//! runtime. One job per skill at a time: a request while one is queued or running is refused
//! (`Conflict`), documented in WIRE.md. Progress and results leave through a channel to the
//! async publisher, so workers never touch zenoh. Every change of a job's state is recorded on
//! disk (`job_store`), so a job outlives a crash as `Failed` ("the trainer restarted").

use std::collections::{BTreeMap, VecDeque};
use std::ops::ControlFlow;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use skillspring_model::em::EmProgress;
use skillspring_model::train::TrainError;
use skillspring_model::TrainedModel;
use skillspring_proto::link::panic_message;
use skillspring_proto::wire::{JobState, JobStatus, ModelMessage, WireModel};
use skillspring_proto::{DemosFile, TrainingSettings};
use tokio::sync::mpsc::UnboundedSender;

use crate::job_store::{JobStore, KEEP_JOBS_PER_SKILL, RESTARTED};
use crate::store::{SharedStore, StoreError};

/// What workers hand to the publisher. The model is boxed: statuses, sent every iteration, stay
/// small.
#[derive(Debug)]
pub enum Outgoing {
    Status(JobStatus),
    Model(Box<ModelMessage>),
}

/// How often a running job's record is rewritten with its iteration.
const RECORD_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The message of a job queued when the trainer was stopped (SIGTERM, SIGINT).
pub const STOPPED_QUEUED: &str = "the trainer was stopped before the job ran";
/// The message of a job running when the trainer was stopped.
pub const STOPPED_RUNNING: &str = "the trainer was stopped during the training";

struct Job {
    status: JobStatus,
    cancel: Arc<AtomicBool>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    queue: VecDeque<(u64, TrainingSettings)>,
    jobs: BTreeMap<u64, Job>,
    stopping: bool,
}

impl State {
    /// Forgets the finished jobs of `skill` beyond the newest [`KEEP_JOBS_PER_SKILL`]; their
    /// ids, for removing their records.
    fn prune(&mut self, skill: &str) -> Vec<u64> {
        let finished: Vec<u64> = self
            .jobs
            .iter()
            .filter(|(_, j)| j.status.skill == skill && j.status.state.is_final())
            .map(|(id, _)| *id)
            .collect();
        let old = &finished[..finished.len().saturating_sub(KEEP_JOBS_PER_SKILL)];
        for id in old {
            self.jobs.remove(id);
        }
        old.to_vec()
    }
}

/// Why a job was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SubmitError {
    #[error("skill `{skill}` already has job {job} {state}; cancel it first or wait for it")]
    Busy {
        skill: String,
        job: u64,
        state: &'static str,
    },
    #[error("the trainer is shutting down")]
    Stopping,
    /// The job's record could not be written: it is not accepted.
    #[error("cannot record the job: {0}")]
    Record(String),
}

/// What a worker runs for a job: EM on the skill's demos (a parameter so that tests can make
/// it fail in every way a worker must survive).
pub type TrainFn = fn(
    &DemosFile,
    &TrainingSettings,
    &mut dyn FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<TrainedModel, TrainError>;

fn train_em(
    demos: &DemosFile,
    settings: &TrainingSettings,
    progress: &mut dyn FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<TrainedModel, TrainError> {
    skillspring_model::train::train(demos, settings, progress)
}

pub struct Jobs {
    state: Mutex<State>,
    wake: Condvar,
    store: Arc<SharedStore>,
    records: JobStore,
    /// Held while a record is written, so that records are written one at a time, each with
    /// the job's state at its writing: the last one on disk is the newest.
    writing: Mutex<()>,
    /// The jobs found unfinished at start, failed (`RESTARTED`): published again for a while.
    restarted: Vec<JobStatus>,
    out: UnboundedSender<Outgoing>,
    train: TrainFn,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A worker that panicked mid-update leaves plain data behind; keep serving.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Jobs {
    pub fn new(store: Arc<SharedStore>, out: UnboundedSender<Outgoing>) -> Arc<Self> {
        Self::with_trainer(store, out, train_em)
    }

    /// The registry, with the jobs the store recorded: one that was queued or running when
    /// the trainer stopped for good is marked `Failed` ([`RESTARTED`]), recorded so and sent
    /// to the publisher; ids go on from the highest ever given.
    pub fn with_trainer(
        store: Arc<SharedStore>,
        out: UnboundedSender<Outgoing>,
        train: TrainFn,
    ) -> Arc<Self> {
        let (records, loaded) = {
            let mut s = store.lock();
            (s.job_store(), std::mem::take(&mut s.loaded_jobs))
        };
        let mut state = State {
            next_id: loaded.last_job + 1,
            ..State::default()
        };
        let mut restarted = Vec::new();
        for (id, mut status) in loaded.jobs {
            if !status.state.is_final() {
                status.state = JobState::Failed;
                status.message = RESTARTED.to_string();
                tracing::warn!(job = id, skill = %status.skill, "job found unfinished: {RESTARTED}, marked failed");
                if let Err(e) = records.write(&status) {
                    tracing::warn!(job = id, "cannot record the job's end: {e}");
                }
                restarted.push(status.clone());
            }
            let cancel = Arc::new(AtomicBool::new(false));
            state.jobs.insert(id, Job { status, cancel });
        }
        let skills: std::collections::BTreeSet<String> = state
            .jobs
            .values()
            .map(|j| j.status.skill.clone())
            .collect();
        for skill in skills {
            for id in state.prune(&skill) {
                if let Err(e) = records.remove(&skill, id) {
                    tracing::warn!(job = id, "cannot remove an old job's record: {e}");
                }
            }
        }
        for status in &restarted {
            let _ = out.send(Outgoing::Status(status.clone()));
        }
        Arc::new(Jobs {
            state: Mutex::new(state),
            wake: Condvar::new(),
            store,
            records,
            writing: Mutex::new(()),
            restarted,
            out,
            train,
        })
    }

    /// Sends the final states of the jobs found unfinished at start to the publisher again:
    /// a subscriber whose session reconnects after the restart then sees them too.
    pub fn republish_restarted(&self) {
        for status in &self.restarted {
            let _ = self.out.send(Outgoing::Status(status.clone()));
        }
    }

    /// Writes job `id`'s record with its state now; nothing if it is no longer registered.
    fn record(&self, id: u64) -> Result<(), StoreError> {
        let _writing = lock(&self.writing);
        let status = lock(&self.state).jobs.get(&id).map(|j| j.status.clone());
        match status {
            Some(status) => self.records.write(&status),
            None => Ok(()),
        }
    }

    /// [`Jobs::record`], a failure logged: the job goes on, and if the trainer dies its older
    /// record still ends it as `Failed` at the next start.
    fn record_or_warn(&self, id: u64) {
        if let Err(e) = self.record(id) {
            tracing::warn!(job = id, "cannot record the job's state: {e}");
        }
    }

    fn remove_records(&self, skill: &str, ids: &[u64]) {
        for &id in ids {
            if let Err(e) = self.records.remove(skill, id) {
                tracing::warn!(job = id, "cannot remove an old job's record: {e}");
            }
        }
    }

    /// Starts `workers` threads.
    pub fn spawn_workers(self: &Arc<Self>, workers: usize) -> Vec<JoinHandle<()>> {
        (0..workers.max(1))
            .map(|w| {
                let jobs = Arc::clone(self);
                std::thread::Builder::new()
                    .name(format!("train-{w}"))
                    .spawn(move || jobs.work())
                    .expect("spawn a worker thread")
            })
            .collect()
    }

    /// Queues a training of `skill`, once its record is on disk.
    pub fn submit(
        &self,
        skill: &str,
        settings: TrainingSettings,
    ) -> Result<JobStatus, SubmitError> {
        let mut st = lock(&self.state);
        if st.stopping {
            return Err(SubmitError::Stopping);
        }
        if let Some(j) = st
            .jobs
            .values()
            .find(|j| j.status.skill == skill && !j.status.state.is_final())
        {
            let state = if j.status.state == JobState::Queued {
                "queued"
            } else {
                "running"
            };
            return Err(SubmitError::Busy {
                skill: skill.to_string(),
                job: j.status.job,
                state,
            });
        }
        let id = st.next_id;
        st.next_id += 1;
        let status = JobStatus {
            skill: skill.to_string(),
            job: id,
            state: JobState::Queued,
            iteration: 0,
            max_iter: settings.max_iter as u64,
            log_likelihood: f64::NAN,
            elapsed_s: 0.0,
            model_version: 0,
            message: String::new(),
            converged: false,
            warnings: Vec::new(),
        };
        st.jobs.insert(
            id,
            Job {
                status: status.clone(),
                cancel: Arc::new(AtomicBool::new(false)),
            },
        );
        drop(st);
        // Registered (the skill is busy) but not queued until its record is on disk, written
        // outside the lock the workers' progress takes.
        if let Err(e) = self.record(id) {
            lock(&self.state).jobs.remove(&id);
            return Err(SubmitError::Record(e.to_string()));
        }
        let mut st = lock(&self.state);
        // A cancel may have come while the record was written.
        let status = st.jobs[&id].status.clone();
        if status.state == JobState::Queued {
            st.queue.push_back((id, settings));
        }
        let pruned = st.prune(skill);
        drop(st);
        self.wake.notify_one();
        self.remove_records(skill, &pruned);
        let _ = self.out.send(Outgoing::Status(status.clone()));
        Ok(status)
    }

    /// Cancels a job of `skill`; `None` if there is no such job.
    pub fn cancel(&self, skill: &str, job: u64) -> Option<JobStatus> {
        let mut st = lock(&self.state);
        let j = st.jobs.get_mut(&job).filter(|j| j.status.skill == skill)?;
        j.cancel.store(true, Ordering::Relaxed);
        if j.status.state == JobState::Queued {
            j.status.state = JobState::Cancelled;
            let status = j.status.clone();
            st.queue.retain(|&(id, _)| id != job);
            drop(st);
            self.record_or_warn(job);
            let _ = self.out.send(Outgoing::Status(status.clone()));
            return Some(status);
        }
        Some(j.status.clone())
    }

    /// The jobs of a skill, newest first.
    pub fn list(&self, skill: &str) -> Vec<JobStatus> {
        let st = lock(&self.state);
        st.jobs
            .values()
            .rev()
            .filter(|j| j.status.skill == skill)
            .map(|j| j.status.clone())
            .collect()
    }

    /// Stops the workers: queued jobs fail ([`STOPPED_QUEUED`]), running ones are stopped
    /// and fail ([`STOPPED_RUNNING`]).
    pub fn stop(&self) {
        let mut st = lock(&self.state);
        st.stopping = true;
        let queued: Vec<u64> = st.queue.drain(..).map(|(id, _)| id).collect();
        for j in st.jobs.values() {
            j.cancel.store(true, Ordering::Relaxed);
        }
        let mut ended = Vec::new();
        for id in &queued {
            if let Some(j) = st.jobs.get_mut(id) {
                j.status.state = JobState::Failed;
                j.status.message = STOPPED_QUEUED.to_string();
                ended.push(j.status.clone());
            }
        }
        drop(st);
        self.wake.notify_all();
        for status in ended {
            self.record_or_warn(status.job);
            let _ = self.out.send(Outgoing::Status(status));
        }
    }

    fn update(&self, job: u64, f: impl FnOnce(&mut JobStatus)) -> JobStatus {
        let mut st = lock(&self.state);
        let j = st
            .jobs
            .get_mut(&job)
            .expect("a running job stays registered until it ends");
        f(&mut j.status);
        j.status.clone()
    }

    fn work(&self) {
        loop {
            let (id, settings, cancel) = {
                let mut st = lock(&self.state);
                loop {
                    if st.stopping {
                        return;
                    }
                    if let Some((id, settings)) = st.queue.pop_front() {
                        break (id, settings, Arc::clone(&st.jobs[&id].cancel));
                    }
                    st = self.wake.wait(st).unwrap_or_else(|p| p.into_inner());
                }
            };
            // A panic in EM (a bug, or data nothing checked) fails this job, frees its skill
            // and leaves the worker serving the queue.
            let start = Instant::now();
            let ran = std::panic::catch_unwind(AssertUnwindSafe(|| {
                self.run(id, start, settings, &cancel)
            }));
            if let Err(panic) = ran {
                let message = format!(
                    "internal error: the training panicked ({}); the trainer goes on",
                    panic_message(panic.as_ref())
                );
                self.finish(id, start, JobState::Failed, 0, message);
            }
        }
    }

    fn run(&self, id: u64, start: Instant, settings: TrainingSettings, cancel: &AtomicBool) {
        let running = self.update(id, |s| s.state = JobState::Running);
        let skill = running.skill.clone();
        self.record_or_warn(id);
        let _ = self.out.send(Outgoing::Status(running));
        let Some(demos) = self.demos_of(&skill) else {
            return self.finish(
                id,
                start,
                JobState::Failed,
                0,
                format!("skill `{skill}` has no demonstrations"),
            );
        };
        tracing::info!(job = id, skill = %skill, demos = demos.demos.len(), components = settings.components, "training");
        // Known from the start: carried by every progress status from here on.
        if let Some(warning) =
            skillspring_model::train::components_warning(demos.demos.len(), &settings)
        {
            tracing::warn!(job = id, skill = %skill, %warning, "few demos per component");
            self.update(id, |s| s.warnings.push(warning));
        }
        match self.train_reporting(id, start, &demos, &settings, cancel) {
            Ok(model) => self.store_trained(id, start, &skill, &demos, &settings, model),
            Err(TrainError::Em(skillspring_model::em::EmError::Cancelled { .. })) => {
                if lock(&self.state).stopping {
                    let message = STOPPED_RUNNING.to_string();
                    self.finish(id, start, JobState::Failed, 0, message)
                } else {
                    self.finish(id, start, JobState::Cancelled, 0, String::new())
                }
            }
            Err(e) => self.finish(id, start, JobState::Failed, 0, e.to_string()),
        }
    }

    /// The skill's demos as a demos file (taken under the store's lock), if it has any.
    fn demos_of(&self, skill: &str) -> Option<DemosFile> {
        let store = self.store.lock();
        let s = store.skills.get(skill)?;
        let meta = s.meta.as_ref()?;
        Some(DemosFile {
            dt: meta.dt,
            frames: meta.frame_names.clone(),
            demos: s.demos.values().cloned().collect(),
        })
        .filter(|d| !d.demos.is_empty())
    }

    /// Trains, publishing a status at every EM iteration and stopping once `cancel` is set.
    fn train_reporting(
        &self,
        id: u64,
        start: Instant,
        demos: &DemosFile,
        settings: &TrainingSettings,
        cancel: &AtomicBool,
    ) -> Result<TrainedModel, TrainError> {
        let mut recorded = Instant::now();
        (self.train)(demos, settings, &mut |p| {
            let status = self.update(id, |s| {
                s.iteration = p.iteration as u64;
                s.log_likelihood = p.log_likelihood;
                s.elapsed_s = start.elapsed().as_secs_f64();
            });
            let _ = self.out.send(Outgoing::Status(status));
            // The record follows the iterations once a second (an fsync each), so a job ended
            // by a crash says how far it got.
            if recorded.elapsed() >= RECORD_EVERY {
                self.record_or_warn(id);
                recorded = Instant::now();
            }
            if cancel.load(Ordering::Relaxed) {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
    }

    /// Ends a job that trained: its warnings noted, the model stored as the skill's next
    /// version and published, Done (or Failed when the model cannot be stored).
    fn store_trained(
        &self,
        id: u64,
        start: Instant,
        skill: &str,
        demos: &DemosFile,
        settings: &TrainingSettings,
        model: TrainedModel,
    ) {
        // The Done status carries the warnings (WIRE.md), which `skill train --wait`
        // prints; the training checked these demos, so the check cannot fail.
        let noise = skillspring_model::train::noise_warning(demos, settings)
            .ok()
            .flatten()
            .map(|w| w.to_string());
        if let Some(warning) = &noise {
            tracing::warn!(job = id, skill = %skill, %warning, "derivative noise");
        }
        let converged = skillspring_model::train::converged(&model.info);
        let capped =
            (!converged).then(|| skillspring_model::train::not_converged_warning(&model.info));
        if let Some(warning) = &capped {
            tracing::warn!(job = id, skill = %skill, %warning, "EM at max_iter");
        }
        self.update(id, |s| {
            s.converged = converged;
            s.warnings.extend(noise.into_iter().chain(capped));
        });
        let file = model.to_file();
        let stored = self.store.add_model(skill, file.clone());
        match stored.map_err(|e| e.to_string()).and_then(|v| {
            WireModel::from_model_file(&file)
                .map(|m| (v, m))
                .map_err(|e| e.to_string())
        }) {
            Ok((version, wire)) => {
                tracing::info!(job = id, skill = %skill, version, iterations = model.info.iterations, log_likelihood = model.info.log_likelihood, "model stored");
                let _ = self.out.send(Outgoing::Model(Box::new(ModelMessage {
                    skill: skill.to_string(),
                    version,
                    model: wire,
                })));
                self.finish(id, start, JobState::Done, version, String::new());
            }
            Err(e) => self.finish(
                id,
                start,
                JobState::Failed,
                0,
                format!("cannot store the model: {e}"),
            ),
        }
    }

    fn finish(&self, id: u64, start: Instant, state: JobState, version: u64, message: String) {
        // A job is final once: a panic after `finish` (in the publisher's send) keeps its state.
        if lock(&self.state)
            .jobs
            .get(&id)
            .is_some_and(|j| j.status.state.is_final())
        {
            return;
        }
        if state == JobState::Failed {
            tracing::warn!(job = id, %message, "training failed");
        }
        let status = self.update(id, |s| {
            s.state = state;
            s.model_version = version;
            s.message = message;
            s.elapsed_s = start.elapsed().as_secs_f64();
        });
        self.record_or_warn(id);
        let _ = self.out.send(Outgoing::Status(status));
    }
}

#[cfg(test)]
mod tests;
