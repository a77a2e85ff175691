//! Training jobs on disk, beside the skill's demos (one trainer on a file store):
//!
//! ```text
//! DATA/skills/<skill>/jobs/<job>.json   a job's state as last recorded (`JobRecord`)
//! ```
//!
//! A record is written durably, as the demos are (`store::write_durably`), when the job is
//! queued (before its id is answered), when it starts running, once a second while it runs
//! (not at every EM iteration, which would cost an fsync each) and when it ends. So after a crash every job the trainer ever
//! answered with an id is on disk, and one that was queued or running is found unfinished:
//! the trainer marks it `Failed` ("the trainer restarted", [`RESTARTED`]) and publishes that.
//!
//! Job ids are global to the trainer and never reused: the next id is one above the highest
//! `<job>.*` file of every skill's `jobs/` (corrupt ones set aside as `.corrupt` included).
//! Only the newest [`KEEP_JOBS_PER_SKILL`] finished jobs of a skill are kept, in memory and on
//! disk; as a skill's newest job is always kept, the highest id stays on disk.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skillspring_proto::wire::{JobState, JobStatus};

use crate::store::{
    create_dir_durably, io, list_dir, numbered, quarantine, read_json, sync_dir, write_durably,
    Anomaly, StoreError,
};

/// Finished jobs kept per skill (in memory for `jobs` queries, and on disk).
pub const KEEP_JOBS_PER_SKILL: usize = 100;

/// The message of a job that was queued or running when the trainer stopped for good (a
/// crash, SIGKILL, power loss): found unfinished at the next start.
pub const RESTARTED: &str = "the trainer restarted";

/// One job's record: its `JobStatus` less the skill (the directory names it). The
/// log-likelihood is `None` before the first iteration (JSON has no NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobRecord {
    job: u64,
    state: JobState,
    iteration: u64,
    max_iter: u64,
    log_likelihood: Option<f64>,
    elapsed_s: f64,
    model_version: u64,
    message: String,
    /// Added with JobStatus/2: absent from older records.
    #[serde(default)]
    converged: bool,
    #[serde(default)]
    warnings: Vec<String>,
}

impl JobRecord {
    fn of(s: &JobStatus) -> JobRecord {
        JobRecord {
            job: s.job,
            state: s.state,
            iteration: s.iteration,
            max_iter: s.max_iter,
            log_likelihood: s.log_likelihood.is_finite().then_some(s.log_likelihood),
            elapsed_s: s.elapsed_s,
            model_version: s.model_version,
            message: s.message.clone(),
            converged: s.converged,
            warnings: s.warnings.clone(),
        }
    }

    fn status(self, skill: &str) -> JobStatus {
        JobStatus {
            skill: skill.to_string(),
            job: self.job,
            state: self.state,
            iteration: self.iteration,
            max_iter: self.max_iter,
            log_likelihood: self.log_likelihood.unwrap_or(f64::NAN),
            elapsed_s: self.elapsed_s,
            model_version: self.model_version,
            message: self.message,
            converged: self.converged,
            warnings: self.warnings,
        }
    }
}

/// What loading found: every readable job, by id, and the highest id ever given.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadedJobs {
    pub jobs: BTreeMap<u64, JobStatus>,
    pub last_job: u64,
}

/// Where the job records of a data directory live; cheap to clone, so that the workers write
/// records without the store's lock.
#[derive(Debug, Clone)]
pub struct JobStore {
    skills_dir: PathBuf,
}

impl JobStore {
    /// The records under `DATA/skills`.
    pub fn new(skills_dir: &Path) -> JobStore {
        JobStore {
            skills_dir: skills_dir.to_path_buf(),
        }
    }

    fn dir(&self, skill: &str) -> PathBuf {
        self.skills_dir.join(skill).join("jobs")
    }

    /// Reads every skill's records (`skills` are the skill directories' names, checked by
    /// the caller); a record that does not parse is set aside as `.corrupt` and its id kept.
    pub fn load(
        &self,
        skills: &[String],
        anomalies: &mut Vec<Anomaly>,
    ) -> Result<LoadedJobs, StoreError> {
        let mut loaded = LoadedJobs::default();
        for skill in skills {
            let dir = self.dir(skill);
            for name in list_dir(&dir, anomalies)? {
                let Some((id, kind)) = numbered(&name) else {
                    continue;
                };
                loaded.last_job = loaded.last_job.max(id);
                if kind != "json" || name != format!("{id}.json") {
                    continue;
                }
                let path = dir.join(&name);
                match read_json::<JobRecord>(&path)? {
                    Ok(record) if record.job == id => {
                        loaded.jobs.insert(id, record.status(skill));
                    }
                    Ok(record) => quarantine(
                        &path,
                        format!("it records job {}, not {id}", record.job),
                        anomalies,
                    )?,
                    Err(reason) => quarantine(&path, reason, anomalies)?,
                }
            }
        }
        Ok(loaded)
    }

    /// Records `status` durably (replacing the job's earlier record).
    pub fn write(&self, status: &JobStatus) -> Result<(), StoreError> {
        let dir = self.dir(&status.skill);
        create_dir_durably(&dir)?;
        let json = serde_json::to_vec(&JobRecord::of(status)).expect("plain data");
        write_durably(&dir.join(format!("{}.json", status.job)), &json)
    }

    /// Removes a finished job's record (pruning).
    pub fn remove(&self, skill: &str, job: u64) -> Result<(), StoreError> {
        let dir = self.dir(skill);
        let path = dir.join(format!("{job}.json"));
        match fs::remove_file(&path) {
            Ok(()) => sync_dir(&dir),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(io("remove", &path)(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(skill: &str, job: u64, state: JobState) -> JobStatus {
        JobStatus {
            skill: skill.into(),
            job,
            state,
            iteration: 3,
            max_iter: 100,
            log_likelihood: f64::NAN,
            elapsed_s: 0.5,
            model_version: 0,
            message: String::new(),
            converged: false,
            warnings: Vec::new(),
        }
    }

    #[test]
    fn records_come_back_with_the_highest_id_also_of_corrupt_ones() {
        let dir = std::env::temp_dir().join(format!("job-store-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let store = JobStore::new(&dir);
        let mut done = status("reach", 2, JobState::Done);
        done.log_likelihood = -1.5;
        done.model_version = 4;
        done.converged = true;
        done.warnings = vec!["warning: few demos".into()];
        store.write(&status("reach", 1, JobState::Running)).unwrap();
        store.write(&done).unwrap();
        store.write(&status("pour", 5, JobState::Queued)).unwrap();
        store.remove("reach", 1).unwrap();
        store.remove("reach", 1).unwrap(); // already gone: fine
        fs::write(dir.join("pour/jobs/7.json"), b"{\"job\": 7, \"sta").unwrap();
        let skills = vec!["pour".to_string(), "reach".to_string()];
        let mut anomalies = Vec::new();
        let loaded = store.load(&skills, &mut anomalies).unwrap();
        assert_eq!(loaded.last_job, 7, "the corrupt record keeps its id taken");
        assert!(
            matches!(&anomalies[..], [Anomaly::Corrupt { set_aside, .. }] if set_aside.ends_with("7.json.corrupt")),
            "{anomalies:?}"
        );
        assert_eq!(loaded.jobs.keys().collect::<Vec<_>>(), [&2, &5]);
        assert_eq!(loaded.jobs[&2], done);
        let queued = &loaded.jobs[&5];
        assert!(queued.log_likelihood.is_nan());
        assert_eq!(
            (queued.skill.as_str(), queued.state, queued.iteration),
            ("pour", JobState::Queued, 3)
        );
        // Loaded again: the set-aside file still holds 7, and is not reported twice.
        let mut again = Vec::new();
        assert_eq!(store.load(&skills, &mut again).unwrap().last_job, 7);
        assert!(again.is_empty(), "{again:?}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
