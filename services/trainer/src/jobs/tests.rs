use std::path::{Path, PathBuf};
use std::time::Duration;

use skillspring_proto::Demo;
use tokio::sync::mpsc::UnboundedReceiver;

use super::*;
use crate::store::{Skill, SkillMeta, Store};
use crate::testing::temp_dir;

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
    let dir = temp_dir("jobs-panic");
    let (mut store, _) = Store::open(&dir).unwrap();
    let demo = Demo {
        q: None,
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
    let jobs = Jobs::with_trainer(Arc::new(SharedStore::new(store)), tx, panicking);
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

fn recorded(skill: &str, job: u64, state: JobState) -> JobStatus {
    JobStatus {
        skill: skill.into(),
        job,
        state,
        iteration: 7,
        max_iter: 100,
        log_likelihood: -2.0,
        elapsed_s: 1.0,
        model_version: 0,
        message: String::new(),
        converged: false,
        warnings: vec!["warning: few demos".into()],
    }
}

/// A data directory for one test holding `records`, as an earlier trainer left them.
fn with_records(test: &str, records: impl IntoIterator<Item = JobStatus>) -> PathBuf {
    let dir = temp_dir(test);
    let (store, _) = Store::open(&dir).unwrap();
    let job_store = store.job_store();
    for record in records {
        job_store.write(&record).unwrap();
    }
    dir
}

/// The jobs of the store in `dir` (with a trainer that panics), and what they publish.
fn jobs_on(dir: &Path) -> (Arc<Jobs>, UnboundedReceiver<Outgoing>) {
    let (store, _) = Store::open(dir).unwrap();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let jobs = Jobs::with_trainer(Arc::new(SharedStore::new(store)), tx, panicking);
    (jobs, rx)
}

#[test]
fn jobs_unfinished_at_start_fail_are_published_and_ids_go_on() {
    let dir = with_records(
        "jobs-restart",
        [
            recorded("reach", 3, JobState::Running),
            recorded("pour", 4, JobState::Done),
            recorded("reach", 9, JobState::Queued),
        ],
    );
    let (jobs, mut rx) = jobs_on(&dir);
    let mut published = Vec::new();
    while let Ok(Outgoing::Status(s)) = rx.try_recv() {
        published.push((s.job, s.state, s.message));
    }
    let failed = |job| (job, JobState::Failed, RESTARTED.to_string());
    assert_eq!(published, [failed(3), failed(9)]);
    let listed: Vec<_> = jobs
        .list("reach")
        .into_iter()
        .map(|s| (s.job, s.state, s.message))
        .collect();
    assert_eq!(listed, [failed(9), failed(3)], "newest first");
    assert_eq!(jobs.list("pour")[0].state, JobState::Done);
    jobs.republish_restarted();
    assert_eq!(std::iter::from_fn(|| rx.try_recv().ok()).count(), 2);
    // The next id is above every recorded one, and its record is on disk before it is
    // answered.
    let next = jobs
        .submit("pour", TrainingSettings::with_components(1))
        .unwrap();
    assert_eq!((next.job, next.state), (10, JobState::Queued));
    jobs.stop();
    drop(jobs);

    let (store, _) = Store::open(&dir).unwrap();
    let states: Vec<_> = store
        .loaded_jobs
        .jobs
        .values()
        .map(|s| (s.job, s.state, s.message.as_str()))
        .collect();
    assert_eq!(
        states,
        [
            (3, JobState::Failed, RESTARTED),
            (4, JobState::Done, ""),
            (9, JobState::Failed, RESTARTED),
            (10, JobState::Failed, STOPPED_QUEUED),
        ],
        "the failures are recorded, as is the job queued at a clean stop"
    );
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn only_the_newest_finished_jobs_of_a_skill_are_kept() {
    let extra = 5;
    let reach = (1..=(KEEP_JOBS_PER_SKILL + extra) as u64)
        .map(|job| recorded("reach", job, JobState::Done));
    let pour = recorded("pour", 1000, JobState::Done);
    let dir = with_records("jobs-prune", reach.chain([pour]));
    let (jobs, _rx) = jobs_on(&dir);
    let reach = jobs.list("reach");
    assert_eq!(reach.len(), KEEP_JOBS_PER_SKILL);
    assert_eq!(reach.last().unwrap().job, extra as u64 + 1, "the oldest go");
    assert_eq!(jobs.list("pour").len(), 1, "another skill's are its own");
    let files = std::fs::read_dir(dir.join("skills/reach/jobs"))
        .unwrap()
        .count();
    assert_eq!(files, KEEP_JOBS_PER_SKILL, "and their records");
    drop(jobs);
    let _ = std::fs::remove_dir_all(&dir);
}
