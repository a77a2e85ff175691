//! Admission: what an add of a demo is decided on, under the lock ([`Store::admit_demo`]),
//! its reservation written outside it ([`Reservation::write`]) and published under it again
//! ([`Store::publish_demo`]).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use skillspring_proto::Demo;

use super::disk::{create_dir_durably, exists, write_durably};
use super::{SkillMeta, Store, StoreError};
use crate::config::{Limits, TrainingTooLarge};

/// A demo being written: what the limits and a retry of its request need to know.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PendingDemo {
    request_id: u64,
    samples: usize,
}

/// Why a demo is not admitted (checked under the lock, before anything is written).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdmitError {
    #[error("the trainer holds {held} skills, the limit (max_skills)")]
    Skills { held: usize },
    #[error("skill `{skill}` has {count} demos, the limit (max_demos_per_skill)")]
    Demos { skill: String, count: usize },
    #[error(transparent)]
    Memory(#[from] TrainingTooLarge),
    #[error(
        "skill `{skill}` has {}-D demos with frames [{}], input dim {} and dt {}; this one is {}-D with frames [{}], input dim {} and dt {}",
        existing.dim, existing.frame_names.join(", "), existing.input_dim, existing.dt,
        new.dim, new.frame_names.join(", "), new.input_dim, new.dt
    )]
    Mismatch {
        skill: String,
        existing: SkillMeta,
        new: SkillMeta,
    },
}

/// What [`Store::admit_demo`] decided.
#[derive(Debug)]
pub enum Admission {
    /// The request id was stored already, under this id: nothing is written.
    Duplicate(u64),
    /// Admitted and its id taken: [`Reservation::write`] it outside the lock, then
    /// [`Store::publish_demo`].
    Reserved(Reservation),
    /// An add this one depends on is being written (the same request id, or the skill's first
    /// demo, which writes `skill.json`): ask again once it is published.
    Wait,
}

/// Called with a demo's path just before it is written; tests block in it to hold a write.
#[derive(Clone)]
pub(crate) struct WriteHook(Arc<dyn Fn(&Path) + Send + Sync>);

impl std::fmt::Debug for WriteHook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("WriteHook")
    }
}

/// An admitted demo's id and files: taken under the lock, written without it.
#[derive(Debug)]
pub struct Reservation {
    skill: String,
    id: u64,
    request_id: u64,
    /// The skill's metadata when this is its first demo: written before the demo.
    meta: Option<SkillMeta>,
    dir: PathBuf,
    /// The skill had no entry before: dropped again if the add fails and leaves nothing.
    new_skill: bool,
    hook: Option<WriteHook>,
}

impl Reservation {
    /// `<id>.request` and `<id>.json`.
    fn paths(&self) -> (PathBuf, PathBuf) {
        let demos = self.dir.join("demos");
        let id = self.id;
        (
            demos.join(format!("{id}.request")),
            demos.join(format!("{id}.json")),
        )
    }

    /// Writes the demo's files durably (`skill.json` first for a skill's first demo, then the
    /// request id, then the demo, each renamed into place once fsynced), touching nothing in
    /// memory. On error no demo or request file is left behind, as far as removing them works.
    pub fn write(&self, demo: &Demo) -> Result<(), StoreError> {
        let (request_path, demo_path) = self.paths();
        create_dir_durably(&self.dir.join("demos"))?;
        if let Some(meta) = &self.meta {
            let meta_json = serde_json::to_vec(meta).expect("plain data");
            write_durably(&self.dir.join("skill.json"), &meta_json)?;
        }
        if self.request_id != 0 {
            write_durably(&request_path, format!("{}\n", self.request_id).as_bytes())?;
        }
        if let Some(hook) = &self.hook {
            (hook.0)(&demo_path);
        }
        let demo_json = serde_json::to_vec(demo).expect("plain data");
        write_durably(&demo_path, &demo_json).inspect_err(|_| {
            // Not fsynced: if a crash brings it back, loading sets it aside as an orphan.
            let _ = fs::remove_file(&request_path);
        })
    }
}

/// The outcome of an add with a request id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Added {
    /// Newly stored under this id.
    Stored(u64),
    /// The request id was already stored, under this id; nothing was written.
    Duplicate(u64),
}

impl Added {
    pub fn id(self) -> u64 {
        match self {
            Added::Stored(id) | Added::Duplicate(id) => id,
        }
    }
}

impl Store {
    /// Decides, under the lock, whether `skill` takes a demo of `samples` samples shaped as
    /// `meta`. A retry of a stored add (its non-zero `request_id` among the newest
    /// [`REMEMBERED_REQUESTS`](super::REMEMBERED_REQUESTS), also when that demo was deleted since) is answered first, before
    /// any limit; then come the skills, the demos per skill and the training memory with the
    /// largest K (the demos being written counted), then the skill's shape. Admitted, the demo's
    /// id is taken, never to be reused, and the demo is counted until it is published.
    pub fn admit_demo(
        &mut self,
        skill: &str,
        meta: &SkillMeta,
        samples: usize,
        request_id: u64,
        limits: &Limits,
    ) -> Result<Admission, AdmitError> {
        let current = self.skills.get(skill);
        if let Some(s) = current.filter(|_| request_id != 0) {
            if let Some(id) = s.requests.id_of(request_id) {
                return Ok(Admission::Duplicate(id));
            }
        }
        if let Some(s) = current {
            let same_request =
                request_id != 0 && s.pending.values().any(|p| p.request_id == request_id);
            if same_request || (s.meta.is_none() && !s.pending.is_empty()) {
                return Ok(Admission::Wait);
            }
        }
        if current.is_none() && self.skills.len() >= limits.max_skills {
            return Err(AdmitError::Skills {
                held: self.skills.len(),
            });
        }
        let (count, held) = current.map_or((0, 0), |s| {
            let stored = s.demos.values().map(|d| d.x.len());
            let pending = s.pending.values().map(|p| p.samples);
            (s.demos.len() + s.pending.len(), stored.chain(pending).sum())
        });
        if count >= limits.max_demos_per_skill {
            let skill = skill.to_string();
            return Err(AdmitError::Demos { skill, count });
        }
        // V = D + U, with U = 1 for time and phase input.
        let dim = meta.dim + meta.input_dim.max(1);
        let (frames, k) = (meta.frame_names.len(), limits.max_components);
        limits.check_training(skill, held.saturating_add(samples), frames, dim, k)?;
        if let Some(existing) = current.and_then(|s| s.meta.as_ref()) {
            if !existing.same_shape(meta) {
                return Err(AdmitError::Mismatch {
                    skill: skill.to_string(),
                    existing: existing.clone(),
                    new: meta.clone(),
                });
            }
        }
        Ok(Admission::Reserved(
            self.reserve(skill, meta, samples, request_id),
        ))
    }

    /// Takes the next id of `skill` (above every stored and pending one) for a demo.
    fn reserve(
        &mut self,
        skill: &str,
        meta: &SkillMeta,
        samples: usize,
        request_id: u64,
    ) -> Reservation {
        let new_skill = !self.skills.contains_key(skill);
        let dir = self.skill_dir(skill);
        let hook = self.write_hook.clone();
        let entry = self.skills.entry(skill.to_string()).or_default();
        let highest = entry.pending.keys().next_back().copied().unwrap_or(0);
        let id = entry.last_id.max(highest) + 1;
        entry.pending.insert(
            id,
            PendingDemo {
                request_id,
                samples,
            },
        );
        Reservation {
            skill: skill.to_string(),
            id,
            request_id,
            meta: entry.meta.is_none().then(|| meta.clone()),
            dir,
            new_skill,
            hook,
        }
    }

    /// Ends a reservation, under the lock: with its files `written`, the demo (and a first
    /// demo's metadata, and its request id) is served from now on; otherwise memory is left as
    /// it was, except that a file the failed add could not remove keeps its id taken, as
    /// loading would.
    pub fn publish_demo(
        &mut self,
        reservation: Reservation,
        demo: Demo,
        written: Result<(), StoreError>,
    ) -> Result<Added, StoreError> {
        if let Err(e) = written {
            self.release(&reservation);
            return Err(e);
        }
        let Reservation {
            skill,
            id,
            request_id,
            meta,
            ..
        } = reservation;
        let entry = self.skills.entry(skill).or_default();
        entry.pending.remove(&id);
        if meta.is_some() {
            entry.meta = meta;
        }
        entry.last_id = entry.last_id.max(id);
        entry.demos.insert(id, demo);
        if request_id != 0 {
            entry.requests.insert(request_id, id);
        }
        Ok(Added::Stored(id))
    }

    /// Drops a reservation whose write failed (or panicked).
    pub(super) fn release(&mut self, reservation: &Reservation) {
        let (request_path, demo_path) = reservation.paths();
        let Some(entry) = self.skills.get_mut(&reservation.skill) else {
            return;
        };
        entry.pending.remove(&reservation.id);
        if exists(&request_path) || exists(&demo_path) {
            entry.last_id = entry.last_id.max(reservation.id);
        } else if reservation.new_skill && entry.is_empty() {
            self.skills.remove(&reservation.skill);
        }
    }

    /// Stores a demo at once, as the trainer does in three steps: with a non-zero
    /// `request_id` already stored, writes nothing and answers `Duplicate`. On error nothing
    /// changes in memory and no demo or request file is left behind; a new skill's directories
    /// and skill.json may stay (the next add rewrites it).
    #[cfg(test)]
    pub(crate) fn add_demo(
        &mut self,
        skill: &str,
        meta: &SkillMeta,
        demo: Demo,
        request_id: u64,
    ) -> Result<Added, StoreError> {
        let limits = Limits::default();
        let admitted = self.admit_demo(skill, meta, demo.x.len(), request_id, &limits);
        match admitted.expect("the tests' demos are within the default limits") {
            Admission::Duplicate(id) => Ok(Added::Duplicate(id)),
            Admission::Reserved(r) => {
                let written = r.write(&demo);
                self.publish_demo(r, demo, written)
            }
            Admission::Wait => unreachable!("nothing is being written while borrowed mutably"),
        }
    }

    /// Calls `hook` with each demo's path just before the demo is written.
    #[cfg(test)]
    pub(crate) fn set_write_hook(&mut self, hook: impl Fn(&Path) + Send + Sync + 'static) {
        self.write_hook = Some(WriteHook(Arc::new(hook)));
    }
}
