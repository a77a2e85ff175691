//! Durable storage of demonstrations and models, one directory per skill:
//!
//! ```text
//! DATA/lock                                  pid of the trainer holding the store (flock)
//! DATA/skills/<skill>/skill.json             dt, frame names, dimensions (first demo fixes them)
//! DATA/skills/<skill>/demos/<id>.json        one demo (the demos file's `Demo` form)
//! DATA/skills/<skill>/demos/<id>.request     the request id the demo was added with, if any
//! DATA/skills/<skill>/demos/<id>.trash-<t>  a deleted demo, in the trash since <t> (unix s)
//! DATA/skills/<skill>/demos/<id>.purged      a deleted demo whose trash time passed (empty)
//! DATA/skills/<skill>/models/<version>.json  a model file
//! DATA/skills/<skill>/jobs/<job>.json        a training job's record (`job_store`)
//! ```
//!
//! Only one trainer uses a data directory: `open` takes an exclusive advisory lock on
//! `DATA/lock` and holds it while the `Store` lives; the kernel drops it when the process
//! ends, however it ends, so a lock file left by a dead trainer never blocks.
//!
//! Every file is written to a temporary name, fsynced, renamed into place and the directory
//! fsynced; a new directory is fsynced into its parent. So a crash leaves either the old state
//! or the new, plus at most a `.tmp` file, which loading reports and removes. A file that does
//! not parse is reported, renamed to `.corrupt` and never served. A write that fails (disk
//! full, read-only, ...) removes its files and leaves the in-memory state as it was.
//!
//! Memory stays bounded however long the trainer trains: of the models only each skill's latest
//! is held, with the versions on disk; an older one is read from its file when asked for. So
//! loading parses only the newest readable model file of a skill (setting aside the corrupt
//! ones above it), and an older file that turns out corrupt is set aside when it is read.
//!
//! A deleted demo goes to the trash: renamed `<id>.trash-<t>`, restorable (renamed back) until
//! `trash_seconds` (a trainer setting) after `t`, then purged: an empty `<id>.purged` is
//! written and the demo's file removed. Purging runs at start and periodically, and a restore
//! after the time finds the demo expired even before it is purged. Every time is given by the
//! caller (`now`, unix seconds), so tests can move the clock. A `<id>.deleted` left by a trainer
//! from before the trash is put in the trash at loading, as deleted then.
//!
//! Ids are never reused: every `<id>.*` file in `demos/` (deleted, corrupt, request-only ones
//! included) keeps its id taken, and every `<version>.*` file in `models/` its version.
//!
//! A demo added with a non-zero request id is stored once: its `<id>.request` is written
//! before the demo is renamed into place, and a second add with the same request id answers
//! with the first one's id. Only the newest [`REMEMBERED_REQUESTS`] request ids of a skill are
//! remembered; a retry of an older one is stored again, as a new demo.
//!
//! The trainer shares the store as a [`SharedStore`]: one lock, never held across a demo's
//! writes. [`Store::admit_demo`] decides under the lock (limits, capacity, shape, request id)
//! and takes the demo's id; [`Reservation::write`] writes and fsyncs it without the lock;
//! [`Store::publish_demo`] serves it, under the lock again. A demo is served only once its
//! files are in place, so a crash between the steps leaves what a crash in a write leaves.
//! An add of a request id being written, or of a skill whose first demo is, waits for it.

mod admit;
mod disk;
mod load;
mod models;
mod requests;
mod shared;
#[cfg(test)]
mod tests;
mod trash;

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skillspring_proto::{Demo, ModelFile};

use crate::job_store::{JobStore, LoadedJobs};

use admit::PendingDemo;
use admit::WriteHook;
pub use admit::{Added, Admission, AdmitError, Reservation};
use disk::lock_data_dir;
pub(crate) use disk::{
    create_dir_durably, io, list_dir, numbered, quarantine, read_json, sync_dir, write_durably,
};
pub use load::Anomaly;
use requests::RecentRequests;
pub use requests::REMEMBERED_REQUESTS;
pub use shared::{AddError, SharedStore};
pub use trash::{unix_now, Restore};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Another live process holds `DATA/lock`.
    #[error(
        "`{}` is in use by another trainer ({}, lock file {}): stop it or choose another --data-dir",
        path.parent().unwrap_or(path).display(),
        pid.map_or("pid unknown".to_string(), |p| format!("pid {p}")),
        path.display()
    )]
    Locked { path: PathBuf, pid: Option<u32> },
    #[error("cannot {action} {}: {source}{}", path.display(), hint(source))]
    Io {
        action: &'static str,
        path: PathBuf,
        source: io::Error,
    },
    #[error("cannot rename {} to {}: {source}{}", from.display(), to.display(), hint(source))]
    Rename {
        from: PathBuf,
        to: PathBuf,
        source: io::Error,
    },
    /// A model file listed at load is no longer there (removed by hand).
    #[error("model version {version} is no longer stored: {} is gone", path.display())]
    ModelGone { version: u64, path: PathBuf },
    /// A model file that does not parse, found when it was read: renamed to `set_aside`.
    #[error(
        "model version {version} is unreadable ({reason}): {} renamed to {}, not served",
        path.display(),
        set_aside.display()
    )]
    CorruptModel {
        version: u64,
        path: PathBuf,
        reason: String,
        set_aside: PathBuf,
    },
}

impl StoreError {
    /// The disk refused an operation (full, read-only, no permission, an I/O error): the
    /// store cannot take the request now and the message says why. `false` for `Locked`,
    /// which only `open` returns, and for a model file gone or corrupt, which retrying does
    /// not bring back.
    pub fn is_unavailable(&self) -> bool {
        matches!(self, StoreError::Io { .. } | StoreError::Rename { .. })
    }
}

/// What the operator can do about the OS errors a store sees in the field.
fn hint(e: &io::Error) -> &'static str {
    match e.raw_os_error() {
        Some(libc::ENOSPC) => " (the disk is full: free space for the data directory)",
        Some(libc::EDQUOT) => " (the disk quota is used up: free space or raise the quota)",
        Some(libc::EROFS) => " (the file system is read-only: remount it read-write)",
        Some(libc::EACCES | libc::EPERM) => {
            " (permission denied: give the trainer write access to the data directory)"
        }
        _ => "",
    }
}

/// What every demo of a skill shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillMeta {
    pub dt: f64,
    pub frame_names: Vec<String>,
    pub dim: usize,
    pub input_dim: usize,
}

/// One skill's stored data, in memory.
#[derive(Debug, Clone, Default)]
pub struct Skill {
    pub meta: Option<SkillMeta>,
    /// Demos by id.
    pub demos: BTreeMap<u64, Demo>,
    /// Highest id ever given (deleted, corrupt and request-only ones included).
    pub last_id: u64,
    /// The deleted demos still restorable: when each was deleted (unix seconds), by id. Their
    /// demos stay on disk only.
    pub trash: BTreeMap<u64, u64>,
    /// The deleted demos whose trash time passed.
    pub purged: BTreeSet<u64>,
    /// The newest readable model, by version; older ones are read from disk (`Store::model`).
    pub latest_model: Option<(u64, ModelFile)>,
    /// The versions with a model file on disk (the latest's included), less those found gone
    /// or unreadable.
    pub model_versions: BTreeSet<u64>,
    /// Highest model version ever given (corrupt ones included).
    pub last_version: u64,
    /// Kept by `publish_demo`; crate-visible only so that tests can build a `Skill`.
    pub(crate) requests: RecentRequests,
    /// The demos admitted and being written (outside the lock), by id: counted against the
    /// limits, never served.
    pub(crate) pending: BTreeMap<u64, PendingDemo>,
}

impl Skill {
    /// Nothing stored, served or being written: an entry a failed first add may drop.
    fn is_empty(&self) -> bool {
        self.meta.is_none()
            && self.demos.is_empty()
            && self.pending.is_empty()
            && self.last_id == 0
            && self.trash.is_empty()
            && self.purged.is_empty()
            && self.model_versions.is_empty()
            && self.last_version == 0
    }
}

impl SkillMeta {
    /// Whether a demo of `other`'s shape fits with the demos of this one.
    fn same_shape(&self, other: &SkillMeta) -> bool {
        self.frame_names == other.frame_names
            && self.dim == other.dim
            && self.input_dim == other.input_dim
            && (self.dt - other.dt).abs() <= 1e-12 * self.dt.abs()
    }
}

/// The data directory, locked for this process while the value lives.
#[derive(Debug)]
pub struct Store {
    root: PathBuf,
    pub skills: BTreeMap<String, Skill>,
    /// The job records found at opening (`job_store`), taken by `Jobs::new`.
    pub loaded_jobs: LoadedJobs,
    /// `DATA/lock`, flocked: closing it (drop, exit, crash) releases the data directory.
    _lock: File,
    write_hook: Option<WriteHook>,
    /// The models being written (outside the lock), by skill and version.
    pending_models: BTreeSet<(String, u64)>,
}

impl Store {
    /// Opens (creating) the data directory, locks it for this process and loads every skill.
    pub fn open(root: &Path) -> Result<(Store, Vec<Anomaly>), StoreError> {
        create_dir_durably(root)?;
        let lock = lock_data_dir(root)?;
        let skills_dir = root.join("skills");
        create_dir_durably(&skills_dir)?;
        let mut store = Store {
            root: root.to_path_buf(),
            skills: BTreeMap::new(),
            loaded_jobs: LoadedJobs::default(),
            _lock: lock,
            write_hook: None,
            pending_models: BTreeSet::new(),
        };
        let mut anomalies = Vec::new();
        for entry in fs::read_dir(&skills_dir).map_err(io("read directory", &skills_dir))? {
            let entry = entry.map_err(io("read directory", &skills_dir))?;
            let name = entry.file_name().to_string_lossy().to_string();
            if !entry.path().is_dir()
                || skillspring_proto::keys::check_name("skill", &name).is_err()
            {
                continue;
            }
            let skill = load::load_skill(&entry.path(), &mut anomalies)?;
            store.skills.insert(name, skill);
        }
        let names: Vec<String> = store.skills.keys().cloned().collect();
        store.loaded_jobs = store.job_store().load(&names, &mut anomalies)?;
        Ok((store, anomalies))
    }

    /// Where the job records are (`job_store`).
    pub fn job_store(&self) -> JobStore {
        JobStore::new(&self.root.join("skills"))
    }

    fn skill_dir(&self, skill: &str) -> PathBuf {
        self.root.join("skills").join(skill)
    }
}
