//! Training jobs: a registry, a queue and a pool of worker threads that run EM off the async
//! runtime. One job per skill at a time: a request while one is queued or running is refused
//! (`Conflict`), documented in WIRE.md. Progress and results leave through a channel to the
//! async publisher, so workers never touch zenoh.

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

use crate::store::Store;

/// What workers hand to the publisher. The model is boxed: statuses, sent every iteration, stay
/// small.
#[derive(Debug)]
pub enum Outgoing {
    Status(JobStatus),
    Model(Box<ModelMessage>),
}

/// Finished jobs kept for `jobs` queries.
const KEEP_FINISHED: usize = 256;

struct Job {
    status: JobStatus,
    settings: TrainingSettings,
    cancel: Arc<AtomicBool>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    queue: VecDeque<u64>,
    jobs: BTreeMap<u64, Job>,
    stopping: bool,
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
    store: Arc<Mutex<Store>>,
    out: UnboundedSender<Outgoing>,
    train: TrainFn,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A worker that panicked mid-update leaves plain data behind; keep serving.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Jobs {
    pub fn new(store: Arc<Mutex<Store>>, out: UnboundedSender<Outgoing>) -> Arc<Self> {
        Self::with_trainer(store, out, train_em)
    }

    pub fn with_trainer(
        store: Arc<Mutex<Store>>,
        out: UnboundedSender<Outgoing>,
        train: TrainFn,
    ) -> Arc<Self> {
        Arc::new(Jobs {
            state: Mutex::new(State {
                next_id: 1,
                ..State::default()
            }),
            wake: Condvar::new(),
            store,
            out,
            train,
        })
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

    /// Queues a training of `skill`.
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
        };
        st.jobs.insert(
            id,
            Job {
                status: status.clone(),
                settings,
                cancel: Arc::new(AtomicBool::new(false)),
            },
        );
        st.queue.push_back(id);
        let finished: Vec<u64> = st
            .jobs
            .iter()
            .filter(|(_, j)| j.status.state.is_final())
            .map(|(id, _)| *id)
            .collect();
        for id in finished
            .iter()
            .take(finished.len().saturating_sub(KEEP_FINISHED))
        {
            st.jobs.remove(id);
        }
        drop(st);
        self.wake.notify_one();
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
            st.queue.retain(|&id| id != job);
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

    /// Stops the workers: queued jobs are dropped, running ones cancelled.
    pub fn stop(&self) {
        let mut st = lock(&self.state);
        st.stopping = true;
        st.queue.clear();
        for j in st.jobs.values() {
            j.cancel.store(true, Ordering::Relaxed);
        }
        drop(st);
        self.wake.notify_all();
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
                    if let Some(id) = st.queue.pop_front() {
                        let j = &st.jobs[&id];
                        break (id, j.settings.clone(), Arc::clone(&j.cancel));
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
        let _ = self.out.send(Outgoing::Status(running));
        let demos = {
            let store = lock(&self.store);
            store.skills.get(&skill).and_then(|s| {
                let meta = s.meta.as_ref()?;
                Some(DemosFile {
                    dt: meta.dt,
                    frames: meta.frame_names.clone(),
                    demos: s.demos.values().cloned().collect(),
                })
            })
        };
        let Some(demos) = demos.filter(|d| !d.demos.is_empty()) else {
            return self.finish(
                id,
                start,
                JobState::Failed,
                0,
                format!("skill `{skill}` has no demonstrations"),
            );
        };
        tracing::info!(job = id, skill = %skill, demos = demos.demos.len(), components = settings.components, "training");
        let result = (self.train)(&demos, &settings, &mut |p| {
            let status = self.update(id, |s| {
                s.iteration = p.iteration as u64;
                s.log_likelihood = p.log_likelihood;
                s.elapsed_s = start.elapsed().as_secs_f64();
            });
            let _ = self.out.send(Outgoing::Status(status));
            if cancel.load(Ordering::Relaxed) {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        match result {
            Ok(model) => {
                // The Done status's message carries the warning (WIRE.md), which `skill train
                // --wait` prints; the training checked these demos, so the check cannot fail.
                let warning = skillspring_model::train::noise_warning(&demos, &settings)
                    .ok()
                    .flatten()
                    .map_or_else(String::new, |w| w.to_string());
                if !warning.is_empty() {
                    tracing::warn!(job = id, skill = %skill, %warning, "derivative noise");
                }
                let file = model.to_file();
                let stored = lock(&self.store).add_model(&skill, file.clone());
                match stored.map_err(|e| e.to_string()).and_then(|v| {
                    WireModel::from_model_file(&file)
                        .map(|m| (v, m))
                        .map_err(|e| e.to_string())
                }) {
                    Ok((version, wire)) => {
                        tracing::info!(job = id, skill = %skill, version, iterations = model.info.iterations, log_likelihood = model.info.log_likelihood, "model stored");
                        let _ = self.out.send(Outgoing::Model(Box::new(ModelMessage {
                            skill: skill.clone(),
                            version,
                            model: wire,
                        })));
                        self.finish(id, start, JobState::Done, version, warning);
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
            Err(skillspring_model::train::TrainError::Em(
                skillspring_model::em::EmError::Cancelled { .. },
            )) => self.finish(id, start, JobState::Cancelled, 0, String::new()),
            Err(e) => self.finish(id, start, JobState::Failed, 0, e.to_string()),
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
        let _ = self.out.send(Outgoing::Status(status));
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use skillspring_proto::Demo;

    use super::*;
    use crate::store::{Skill, SkillMeta};

    fn panicking(
        _: &DemosFile,
        _: &TrainingSettings,
        _: &mut dyn FnMut(&EmProgress) -> ControlFlow<()>,
    ) -> Result<TrainedModel, TrainError> {
        panic!("deliberate panic in EM")
    }

    fn wait_final(jobs: &Jobs, skill: &str, job: u64) -> JobStatus {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let s = jobs.list(skill).into_iter().find(|s| s.job == job).unwrap();
            if s.state.is_final() || Instant::now() > deadline {
                return s;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn a_panicking_training_fails_its_job_frees_the_skill_and_the_worker_goes_on() {
        let dir = std::env::temp_dir().join(format!("jobs-panic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (mut store, _) = Store::open(&dir).unwrap();
        let demo = Demo {
            t: None,
            x: vec![vec![0.0]; 3],
            dx: None,
            ddx: None,
            input: None,
            frames: vec![],
        };
        store.skills.insert(
            "reach".into(),
            Skill {
                meta: Some(SkillMeta {
                    dt: 0.01,
                    frame_names: vec![],
                    dim: 1,
                    input_dim: 0,
                }),
                demos: BTreeMap::from([(1, demo)]),
                ..Skill::default()
            },
        );
        let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
        let jobs = Jobs::with_trainer(Arc::new(Mutex::new(store)), tx, panicking);
        let workers = jobs.spawn_workers(1);
        for _ in 0..2 {
            // The second submission is accepted (the skill is free) and run (the worker lives).
            let job = jobs
                .submit("reach", TrainingSettings::with_components(1))
                .unwrap()
                .job;
            let status = wait_final(&jobs, "reach", job);
            assert_eq!(status.state, JobState::Failed, "{status:?}");
            assert!(
                status.message.contains("deliberate panic in EM"),
                "{}",
                status.message
            );
        }
        jobs.stop();
        for w in workers {
            w.join().unwrap();
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
