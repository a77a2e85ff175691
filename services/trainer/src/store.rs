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

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use skillspring_proto::{Demo, ModelFile};

use crate::config::{Limits, TrainingTooLarge};
use crate::job_store::{JobStore, LoadedJobs};

/// How many request ids of a skill are remembered for answering retried adds.
pub const REMEMBERED_REQUESTS: usize = 4096;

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

pub(crate) fn io<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn rename(from: &Path, to: &Path) -> Result<(), StoreError> {
    fs::rename(from, to).map_err(|source| StoreError::Rename {
        from: from.to_path_buf(),
        to: to.to_path_buf(),
        source,
    })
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

/// The request ids of a skill's newest adds (demo id by request id), at most
/// [`REMEMBERED_REQUESTS`] of them: the oldest demo's is forgotten first.
#[derive(Debug, Clone, Default)]
pub(crate) struct RecentRequests {
    id_by_request: HashMap<u64, u64>,
    request_by_id: BTreeMap<u64, u64>,
}

impl RecentRequests {
    fn id_of(&self, request_id: u64) -> Option<u64> {
        self.id_by_request.get(&request_id).copied()
    }

    fn insert(&mut self, request_id: u64, id: u64) {
        if let Some(earlier) = self.id_by_request.insert(request_id, id) {
            self.request_by_id.remove(&earlier);
        }
        self.request_by_id.insert(id, request_id);
        while self.request_by_id.len() > REMEMBERED_REQUESTS {
            let (oldest, request) = self.request_by_id.pop_first().expect("more than the bound");
            if self.id_by_request.get(&request) == Some(&oldest) {
                self.id_by_request.remove(&request);
            }
        }
    }
}

/// What loading found wrong and what it did about it (reported in the log, never served).
#[derive(Debug, Clone, PartialEq)]
pub enum Anomaly {
    /// The temporary file of a write cut short by a crash: removed. Its write had not been
    /// acknowledged.
    PartialWrite(PathBuf),
    /// A file that does not parse: renamed to `set_aside`.
    Corrupt {
        path: PathBuf,
        reason: String,
        set_aside: PathBuf,
    },
    /// A demo of a skill whose `skill.json` is missing or unreadable, so it cannot be checked
    /// against the others: not served, left in place.
    Unchecked(PathBuf),
    /// A `.request` without its demo (an add cut short by a crash after the request id was
    /// written, before the demo was): renamed to `set_aside`; its id stays taken.
    OrphanRequest {
        path: PathBuf,
        request_id: u64,
        set_aside: PathBuf,
    },
}

impl std::fmt::Display for Anomaly {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Anomaly::PartialWrite(path) => write!(
                f,
                "{}: partial write from an earlier crash (never acknowledged): removed",
                path.display()
            ),
            Anomaly::Corrupt {
                path,
                reason,
                set_aside,
            } => write!(
                f,
                "{}: unreadable ({reason}): renamed to {}, not served",
                path.display(),
                set_aside.display()
            ),
            Anomaly::Unchecked(path) => write!(
                f,
                "{}: not served, left in place: the skill's skill.json is missing or unreadable, so the demo cannot be checked",
                path.display()
            ),
            Anomaly::OrphanRequest {
                path,
                request_id,
                set_aside,
            } => write!(
                f,
                "{}: request {request_id} was recorded but its demo never stored (an add cut short by a crash, never acknowledged): renamed to {}, its id is not reused",
                path.display(),
                set_aside.display()
            ),
        }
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

/// Writes a model file durably, creating its directory.
fn write_model(path: &Path, model: &ModelFile) -> Result<(), StoreError> {
    create_dir_durably(path.parent().expect("model paths have a parent"))?;
    write_durably(path, &serde_json::to_vec(model).expect("plain data"))
}

/// Writes a new `path` durably: temporary file, fsync, rename, fsync of the directory. On
/// failure it removes what it wrote (best effort) and says which step failed.
pub(crate) fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().expect("store paths have a parent");
    let name = path
        .file_name()
        .expect("store paths have a name")
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = File::create(&tmp)
        .map_err(io("create", &tmp))
        .and_then(|mut f| {
            f.write_all(bytes).map_err(io("write", &tmp))?;
            f.sync_all().map_err(io("fsync", &tmp))
        })
        .and_then(|()| rename(&tmp, path));
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    sync_dir(dir).inspect_err(|_| {
        let _ = fs::remove_file(path);
    })
}

pub(crate) fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io("fsync directory", dir))
}

/// Creates `dir` and its missing parents, fsyncing the parent of each one it creates, so a
/// crash cannot lose a directory whose files were fsynced.
pub(crate) fn create_dir_durably(dir: &Path) -> Result<(), StoreError> {
    let mut missing = Vec::new();
    let mut next = Some(dir);
    while let Some(d) = next.filter(|d| !d.as_os_str().is_empty() && !d.is_dir()) {
        missing.push(d);
        next = d.parent();
    }
    for d in missing.into_iter().rev() {
        match fs::create_dir(d) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && d.is_dir() => continue,
            Err(e) => return Err(io("create directory", d)(e)),
        }
        let parent = d.parent().filter(|p| !p.as_os_str().is_empty());
        sync_dir(parent.unwrap_or(Path::new(".")))?;
    }
    Ok(())
}

/// Takes `DATA/lock` for this process (non-blocking) and writes the pid into it.
fn lock_data_dir(root: &Path) -> Result<File, StoreError> {
    let path = root.join("lock");
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io("open", &path))?;
    // SAFETY: flock only takes a file descriptor, which `file` keeps open during the call.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
            return Err(io("lock", &path)(e));
        }
        // The holder may not have written its pid yet: then it is unknown.
        let mut text = String::new();
        let pid = file
            .read_to_string(&mut text)
            .ok()
            .and_then(|_| text.trim().parse().ok());
        return Err(StoreError::Locked { path, pid });
    }
    // Overwritten in place, then cut: no new block is needed, even on a full disk.
    let pid = format!("{}\n", std::process::id());
    file.write_all_at(pid.as_bytes(), 0)
        .and_then(|()| file.set_len(pid.len() as u64))
        .map_err(io("write the pid into", &path))?;
    Ok(file)
}

/// `<id>.<rest>` -> (id, rest), for the numbered files of `demos/` and `models/`.
pub(crate) fn numbered(name: &str) -> Option<(u64, &str)> {
    let (digits, rest) = name.split_once('.')?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((digits.parse().ok()?, rest))
}

/// `Ok(Err(reason))` when the file was read but does not parse.
pub(crate) fn read_json<T: for<'de> Deserialize<'de>>(
    path: &Path,
) -> Result<Result<T, String>, StoreError> {
    let bytes = fs::read(path).map_err(io("read", path))?;
    Ok(serde_json::from_slice(&bytes).map_err(|e| e.to_string()))
}

fn read_request_id(path: &Path) -> Result<Result<u64, String>, StoreError> {
    let bytes = fs::read(path).map_err(io("read", path))?;
    Ok(std::str::from_utf8(&bytes)
        .ok()
        .and_then(|t| t.trim().parse::<u64>().ok())
        .filter(|&r| r != 0)
        .ok_or_else(|| "not a request id (a positive integer)".to_string()))
}

pub(crate) fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(suffix);
    PathBuf::from(name)
}

pub(crate) fn quarantine(
    path: &Path,
    reason: String,
    anomalies: &mut Vec<Anomaly>,
) -> Result<(), StoreError> {
    let set_aside = with_suffix(path, ".corrupt");
    rename(path, &set_aside)?;
    anomalies.push(Anomaly::Corrupt {
        path: path.to_path_buf(),
        reason,
        set_aside,
    });
    Ok(())
}

/// The entries of `dir` by name (none when it does not exist); `.tmp` files are removed and
/// reported.
pub(crate) fn list_dir(
    dir: &Path,
    anomalies: &mut Vec<Anomaly>,
) -> Result<Vec<String>, StoreError> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut names = Vec::new();
    for entry in fs::read_dir(dir).map_err(io("read directory", dir))? {
        let entry = entry.map_err(io("read directory", dir))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name.ends_with(".tmp") {
            let path = entry.path();
            fs::remove_file(&path).map_err(io("remove", &path))?;
            anomalies.push(Anomaly::PartialWrite(path));
        } else {
            names.push(name);
        }
    }
    Ok(names)
}

/// What a restore found.
#[derive(Debug, Clone, PartialEq)]
pub enum Restore {
    /// Back under its id.
    Restored { samples: usize },
    /// The demo is stored, not deleted.
    NotDeleted,
    /// Deleted, and its trash time has passed.
    Expired,
    /// No demo of that id was deleted (none was ever stored, or the skill is unknown).
    NeverDeleted,
    /// The trashed file does not parse (left in place).
    Unreadable(String),
}

/// Whether a demo deleted at `at` is past its trash time at `now`.
fn expired(at: u64, now: u64, trash_seconds: u64) -> bool {
    now >= at.saturating_add(trash_seconds)
}

/// Seconds since 1970 on this host's clock (0 if it is set before).
pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Whether anything is at `path` (a file that a failed add could not remove).
fn exists(path: &Path) -> bool {
    fs::symlink_metadata(path).is_ok()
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
            let skill = Self::load_skill(&entry.path(), &mut anomalies)?;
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

    fn load_skill(dir: &Path, anomalies: &mut Vec<Anomaly>) -> Result<Skill, StoreError> {
        let mut skill = Skill::default();
        list_dir(dir, anomalies)?; // only for the `.tmp` of skill.json
        let meta_path = dir.join("skill.json");
        if meta_path.exists() {
            match read_json::<SkillMeta>(&meta_path)? {
                Ok(m) => skill.meta = Some(m),
                Err(reason) => quarantine(&meta_path, reason, anomalies)?,
            }
        }

        let demos_dir = dir.join("demos");
        let mut demo_files = BTreeSet::new();
        let mut deleted_files = BTreeSet::new();
        let mut legacy_deleted = BTreeSet::new(); // `<id>.deleted`, from before the trash
        let mut set_aside_files = BTreeSet::new(); // `.json.corrupt` from an earlier load
        let mut request_files = BTreeSet::new();
        for name in list_dir(&demos_dir, anomalies)? {
            let Some((id, kind)) = numbered(&name) else {
                continue;
            };
            skill.last_id = skill.last_id.max(id);
            if let Some(at) = kind.strip_prefix("trash-").and_then(|t| t.parse().ok()) {
                skill.trash.insert(id, at);
                deleted_files.insert(id);
                continue;
            }
            match kind {
                "json" => demo_files.insert(id),
                "deleted" => legacy_deleted.insert(id) && deleted_files.insert(id),
                "purged" => skill.purged.insert(id) && deleted_files.insert(id),
                "json.corrupt" => set_aside_files.insert(id),
                "request" => request_files.insert(id),
                _ => false,
            };
        }
        let now = unix_now();
        for &id in &legacy_deleted {
            let to = demos_dir.join(format!("{id}.trash-{now}"));
            rename(&demos_dir.join(format!("{id}.deleted")), &to)?;
            skill.trash.insert(id, now);
        }
        if !legacy_deleted.is_empty() {
            sync_dir(&demos_dir)?;
        }
        // A purge cut short by a crash leaves both: the purge is done.
        for &id in &skill.purged {
            if let Some(at) = skill.trash.remove(&id) {
                let path = demos_dir.join(format!("{id}.trash-{at}"));
                fs::remove_file(&path).map_err(io("remove", &path))?;
            }
        }
        for &id in &demo_files {
            let path = demos_dir.join(format!("{id}.json"));
            match read_json::<Demo>(&path)? {
                Ok(demo) => {
                    skill.demos.insert(id, demo);
                }
                Err(reason) => quarantine(&path, reason, anomalies)?,
            }
        }
        if skill.meta.is_none() && !skill.demos.is_empty() {
            // skill.json is written before the first demo; without it the demos cannot be
            // checked against each other, so they are not served.
            for id in skill.demos.keys() {
                anomalies.push(Anomaly::Unchecked(demos_dir.join(format!("{id}.json"))));
            }
            skill.demos.clear();
        }
        // In demo id order, so the newest are the ones remembered.
        for &id in &request_files {
            let path = demos_dir.join(format!("{id}.request"));
            let request_id = match read_request_id(&path)? {
                Ok(r) => r,
                Err(reason) => {
                    quarantine(&path, reason, anomalies)?;
                    continue;
                }
            };
            if skill.demos.contains_key(&id) || deleted_files.contains(&id) {
                skill.requests.insert(request_id, id);
            } else if !demo_files.contains(&id) && !set_aside_files.contains(&id) {
                let set_aside = with_suffix(&path, ".orphan");
                rename(&path, &set_aside)?;
                anomalies.push(Anomaly::OrphanRequest {
                    path,
                    request_id,
                    set_aside,
                });
            }
            // Otherwise its demo is corrupt or unchecked (reported above): a retry stores
            // the demo again.
        }

        let models_dir = dir.join("models");
        for name in list_dir(&models_dir, anomalies)? {
            let Some((version, kind)) = numbered(&name) else {
                continue;
            };
            skill.last_version = skill.last_version.max(version);
            // Only `<version>.json` is read back; another spelling (`07.json`) just keeps its
            // version taken.
            if kind == "json" && name == format!("{version}.json") {
                skill.model_versions.insert(version);
            }
        }
        // Newest first, down to the first that parses: the older ones are read when asked for.
        let mut unreadable = Vec::new();
        for &version in skill.model_versions.iter().rev() {
            let path = models_dir.join(format!("{version}.json"));
            match read_json::<ModelFile>(&path)? {
                Ok(model) => {
                    skill.latest_model = Some((version, model));
                    break;
                }
                Err(reason) => {
                    quarantine(&path, reason, anomalies)?;
                    unreadable.push(version);
                }
            }
        }
        for version in unreadable {
            skill.model_versions.remove(&version);
        }
        Ok(skill)
    }

    fn skill_dir(&self, skill: &str) -> PathBuf {
        self.root.join("skills").join(skill)
    }

    /// Decides, under the lock, whether `skill` takes a demo of `samples` samples shaped as
    /// `meta`. A retry of a stored add (its non-zero `request_id` among the newest
    /// [`REMEMBERED_REQUESTS`], also when that demo was deleted since) is answered first, before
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
    fn release(&mut self, reservation: &Reservation) {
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

    /// Deletes a demo at `now` (unix seconds) into the trash (its id stays taken); `false`
    /// when there is none with that id.
    pub fn delete_demo(&mut self, skill: &str, id: u64, now: u64) -> Result<bool, StoreError> {
        let dir = self.skill_dir(skill).join("demos");
        let Some(entry) = self.skills.get_mut(skill) else {
            return Ok(false);
        };
        if !entry.demos.contains_key(&id) {
            return Ok(false);
        }
        let from = dir.join(format!("{id}.json"));
        let to = dir.join(format!("{id}.trash-{now}"));
        rename(&from, &to)?;
        // Renamed: the demo is gone whether or not the fsync below succeeds.
        entry.demos.remove(&id);
        entry.trash.insert(id, now);
        sync_dir(&dir)?;
        Ok(true)
    }

    /// Brings a deleted demo back from the trash at `now`, if it was deleted less than
    /// `trash_seconds` ago; one whose time passed is purged now (`Expired`).
    pub fn restore_demo(
        &mut self,
        skill: &str,
        id: u64,
        now: u64,
        trash_seconds: u64,
    ) -> Result<Restore, StoreError> {
        let dir = self.skill_dir(skill).join("demos");
        let Some(entry) = self.skills.get_mut(skill) else {
            return Ok(Restore::NeverDeleted);
        };
        if entry.demos.contains_key(&id) {
            return Ok(Restore::NotDeleted);
        }
        if entry.purged.contains(&id) {
            return Ok(Restore::Expired);
        }
        let Some(&at) = entry.trash.get(&id) else {
            return Ok(Restore::NeverDeleted);
        };
        if expired(at, now, trash_seconds) {
            self.purge_demo(skill, id)?;
            return Ok(Restore::Expired);
        }
        let entry = self.skills.get_mut(skill).expect("looked up above");
        let from = dir.join(format!("{id}.trash-{at}"));
        let demo = match read_json::<Demo>(&from)? {
            Ok(demo) => demo,
            Err(reason) => return Ok(Restore::Unreadable(reason)),
        };
        rename(&from, &dir.join(format!("{id}.json")))?;
        entry.trash.remove(&id);
        let samples = demo.x.len();
        entry.demos.insert(id, demo);
        sync_dir(&dir)?;
        Ok(Restore::Restored { samples })
    }

    /// Purges every deleted demo whose trash time has passed at `now`; the ones purged, by
    /// skill. A failure leaves the rest for the next purge.
    pub fn purge_trash(
        &mut self,
        now: u64,
        trash_seconds: u64,
    ) -> Result<Vec<(String, u64)>, StoreError> {
        let due: Vec<(String, u64)> = self
            .skills
            .iter()
            .flat_map(|(name, s)| {
                s.trash
                    .iter()
                    .filter(|(_, &at)| expired(at, now, trash_seconds))
                    .map(|(&id, _)| (name.clone(), id))
            })
            .collect();
        for (skill, id) in &due {
            self.purge_demo(skill, *id)?;
        }
        Ok(due)
    }

    /// Writes `<id>.purged` (keeping the id), then removes the trashed demo.
    fn purge_demo(&mut self, skill: &str, id: u64) -> Result<(), StoreError> {
        let dir = self.skill_dir(skill).join("demos");
        let Some(entry) = self.skills.get_mut(skill) else {
            return Ok(());
        };
        let Some(&at) = entry.trash.get(&id) else {
            return Ok(());
        };
        write_durably(&dir.join(format!("{id}.purged")), b"")?;
        entry.trash.remove(&id);
        entry.purged.insert(id);
        let path = dir.join(format!("{id}.trash-{at}"));
        fs::remove_file(&path).map_err(io("remove", &path))?;
        sync_dir(&dir)
    }

    /// Stores a model as the skill's next version and returns that version. On error nothing
    /// changes in memory and nothing written is left behind.
    pub fn add_model(&mut self, skill: &str, model: ModelFile) -> Result<u64, StoreError> {
        let (version, path) = self.reserve_model(skill);
        let written = write_model(&path, &model);
        self.publish_model(skill, version, &path, model, written)
    }

    /// Takes `skill`'s next model version (above every stored and pending one) and its path.
    fn reserve_model(&mut self, skill: &str) -> (u64, PathBuf) {
        let last = self.skills.get(skill).map_or(0, |s| s.last_version);
        let of_skill = (skill.to_string(), 0)..=(skill.to_string(), u64::MAX);
        let pending = self.pending_models.range(of_skill).next_back();
        let version = last.max(pending.map_or(0, |(_, v)| *v)) + 1;
        self.pending_models.insert((skill.to_string(), version));
        let dir = self.skill_dir(skill).join("models");
        (version, dir.join(format!("{version}.json")))
    }

    /// Ends a model's reservation: served once `written`; otherwise only a file the failed
    /// write could not remove keeps its version taken.
    fn publish_model(
        &mut self,
        skill: &str,
        version: u64,
        path: &Path,
        model: ModelFile,
        written: Result<(), StoreError>,
    ) -> Result<u64, StoreError> {
        self.pending_models.remove(&(skill.to_string(), version));
        if let Err(e) = written {
            if exists(path) {
                let entry = self.skills.entry(skill.to_string()).or_default();
                entry.last_version = entry.last_version.max(version);
            }
            return Err(e);
        }
        let entry = self.skills.entry(skill.to_string()).or_default();
        entry.last_version = entry.last_version.max(version);
        entry.model_versions.insert(version);
        // The one it replaces is on disk, read from there when asked for.
        if entry
            .latest_model
            .as_ref()
            .is_none_or(|(v, _)| *v < version)
        {
            entry.latest_model = Some((version, model));
        }
        Ok(version)
    }

    /// Model `version` of `skill`, or its latest with `None`; `Ok(None)` when there is none. An
    /// older version is read from its file and parsed as loading does. One whose file is gone
    /// (`ModelGone`) or does not parse (`CorruptModel`: renamed to `.corrupt`, as loading
    /// does) is no longer listed, so later asks answer `Ok(None)`.
    pub fn model(
        &mut self,
        skill: &str,
        version: Option<u64>,
    ) -> Result<Option<(u64, ModelFile)>, StoreError> {
        let dir = self.skill_dir(skill).join("models");
        let Some(entry) = self.skills.get_mut(skill) else {
            return Ok(None);
        };
        let latest = entry.latest_model.as_ref();
        let Some(version) = version.or(latest.map(|(v, _)| *v)) else {
            return Ok(None);
        };
        if let Some((v, model)) = latest.filter(|(v, _)| *v == version) {
            return Ok(Some((*v, model.clone())));
        }
        if !entry.model_versions.contains(&version) {
            return Ok(None);
        }
        let path = dir.join(format!("{version}.json"));
        let parsed = match read_json::<ModelFile>(&path) {
            Ok(parsed) => parsed,
            Err(StoreError::Io { source, .. }) if source.kind() == io::ErrorKind::NotFound => {
                entry.model_versions.remove(&version);
                return Err(StoreError::ModelGone { version, path });
            }
            Err(e) => return Err(e),
        };
        match parsed {
            Ok(model) => Ok(Some((version, model))),
            Err(reason) => {
                let set_aside = with_suffix(&path, ".corrupt");
                // Still listed if this fails: the next ask tries again.
                rename(&path, &set_aside)?;
                entry.model_versions.remove(&version);
                Err(StoreError::CorruptModel {
                    version,
                    path,
                    reason,
                    set_aside,
                })
            }
        }
    }
}

/// How long an add waits for another one it depends on to be written (the same request id,
/// or the skill's first demo) before it answers `Unavailable`.
const WAIT_FOR_WRITE: Duration = Duration::from_secs(30);

/// Why an add stored nothing.
#[derive(Debug, thiserror::Error)]
pub enum AddError {
    #[error(transparent)]
    Refused(#[from] AdmitError),
    #[error("cannot store the demo: {0}")]
    Store(#[from] StoreError),
    #[error("cannot store the demo: an add of skill `{skill}` it waits for (the same request id, or the skill's first demo) is still being written after {}s: try again", WAIT_FOR_WRITE.as_secs())]
    StillWriting { skill: String },
}

/// The store as the handlers and the workers share it. Its one lock is taken to decide and
/// to change memory, never across a demo's fsyncs: an add is admitted and its id taken under
/// the lock, written outside it, then published under it again, so lists and gets go on
/// meanwhile and never see a demo before it is on disk.
#[derive(Debug)]
pub struct SharedStore {
    store: Mutex<Store>,
    /// Notified whenever a reservation ends, for the adds that wait on one.
    published: Condvar,
}

impl SharedStore {
    pub fn new(store: Store) -> SharedStore {
        SharedStore {
            store: Mutex::new(store),
            published: Condvar::new(),
        }
    }

    /// The store, for what is decided and done in memory (a panic that held it left plain
    /// data behind: keep serving).
    pub fn lock(&self) -> MutexGuard<'_, Store> {
        self.store.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Admits (waiting for an add it depends on), writes without the lock, publishes.
    pub fn add_demo(
        &self,
        skill: &str,
        meta: &SkillMeta,
        demo: Demo,
        request_id: u64,
        limits: &Limits,
    ) -> Result<Added, AddError> {
        let deadline = Instant::now() + WAIT_FOR_WRITE;
        let mut store = self.lock();
        let reservation = loop {
            match store.admit_demo(skill, meta, demo.x.len(), request_id, limits)? {
                Admission::Duplicate(id) => return Ok(Added::Duplicate(id)),
                Admission::Reserved(r) => break r,
                Admission::Wait => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        let skill = skill.to_string();
                        return Err(AddError::StillWriting { skill });
                    }
                    store = match self.published.wait_timeout(store, left) {
                        Ok((store, _)) => store,
                        Err(p) => p.into_inner().0,
                    };
                }
            }
        };
        drop(store);
        let written =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reservation.write(&demo)));
        let mut store = self.lock();
        let added = match written {
            Ok(written) => store.publish_demo(reservation, demo, written),
            Err(panic) => {
                store.release(&reservation);
                drop(store);
                self.published.notify_all();
                std::panic::resume_unwind(panic);
            }
        };
        drop(store);
        self.published.notify_all();
        Ok(added?)
    }

    /// Stores a model as its skill's next version: the version taken under the lock, the file
    /// written without it, served under it again.
    pub fn add_model(&self, skill: &str, model: ModelFile) -> Result<u64, StoreError> {
        let (version, path) = self.lock().reserve_model(skill);
        let written =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| write_model(&path, &model)));
        let mut store = self.lock();
        match written {
            Ok(written) => store.publish_model(skill, version, &path, model, written),
            Err(panic) => {
                store.pending_models.remove(&(skill.to_string(), version));
                drop(store);
                std::panic::resume_unwind(panic);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::process::Command;

    use skillspring_proto::{
        FrameMatrix, FrameOffset, FrameSpec, InputKind, InputSpec, ModelInfo, TrainingSettings,
    };

    use super::*;

    /// A process forked while a file is open shares it until it execs, so its flock is still
    /// held and, if removed, its space not freed: the tests that fork (`mount`) must not run
    /// while another drops and reopens a store. The store tests run one at a time.
    fn serial() -> std::sync::MutexGuard<'static, ()> {
        static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
        SERIAL
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// A fresh directory for one test, unique per process and test.
    fn temp_dir(test: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("skillspring-store-{}-{test}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn meta() -> SkillMeta {
        SkillMeta {
            dt: 0.01,
            frame_names: vec!["start".into()],
            dim: 2,
            input_dim: 1,
        }
    }

    /// A two-sample 2-D demo, told apart by `x0` (a few hundred bytes: one page on disk).
    fn demo(x0: f64) -> Demo {
        Demo {
            t: None,
            x: vec![vec![x0, 0.0], vec![x0, 1.0]],
            dx: None,
            ddx: None,
            input: None,
            frames: vec![FrameSpec {
                a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
                b: FrameOffset::Constant(vec![0.0, 0.0]),
            }],
        }
    }

    fn model(log_likelihood: f64) -> ModelFile {
        ModelFile {
            priors: vec![1.0],
            mu: vec![vec![vec![0.0; 3]]],
            sigma: vec![vec![vec![
                vec![1.0, 0.0, 0.0],
                vec![0.0, 1.0, 0.0],
                vec![0.0, 0.0, 1.0],
            ]]],
            info: ModelInfo {
                frame_names: vec!["start".into()],
                kp: 100.0,
                kv: 20.0,
                input: InputSpec {
                    kind: InputKind::Time,
                    dim: 1,
                    phase_alpha: 1.0,
                    phase_tau: 1.0,
                    min: Vec::new(),
                    max: Vec::new(),
                },
                dt: 0.01,
                steps: 2,
                log_likelihood,
                iterations: 1,
                log_likelihood_history: vec![log_likelihood],
                settings: TrainingSettings::with_components(1),
            },
        }
    }

    fn open(dir: &Path) -> (Store, Vec<Anomaly>) {
        let (store, anomalies) = Store::open(dir).unwrap();
        for a in &anomalies {
            println!("anomaly: {a}");
        }
        (store, anomalies)
    }

    fn add(store: &mut Store, skill: &str, x0: f64, request_id: u64) -> Added {
        store
            .add_demo(skill, &meta(), demo(x0), request_id)
            .unwrap()
    }

    /// The names in `dir`, sorted.
    fn names(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_second_trainer_on_the_directory_is_refused_with_the_holders_pid() {
        let _serial = serial();
        let dir = temp_dir("locked");
        let (_store, _) = open(&dir);
        let err = Store::open(&dir).unwrap_err();
        println!("second open: {err}");
        let pid = std::process::id();
        assert!(
            matches!(err, StoreError::Locked { pid: Some(p), .. } if p == pid),
            "{err:?}"
        );
        let message = err.to_string();
        for part in [
            format!("`{}` is in use by another trainer", dir.display()),
            format!("pid {pid}"),
            format!("lock file {}", dir.join("lock").display()),
            "choose another --data-dir".to_string(),
        ] {
            assert!(message.contains(&part), "{message:?} lacks {part:?}");
        }
        assert!(!err.is_unavailable());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_lock_file_left_by_a_closed_store_does_not_block() {
        let _serial = serial();
        let dir = temp_dir("stale-lock");
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
        drop(store);
        // As a dead trainer with a longer pid would leave it: the kernel released its flock.
        fs::write(dir.join("lock"), "4194304999\n").unwrap();
        let (store, anomalies) = open(&dir);
        assert!(anomalies.is_empty());
        assert_eq!(store.skills["reach"].demos[&1], demo(1.0));
        assert_eq!(
            fs::read_to_string(dir.join("lock")).unwrap(),
            format!("{}\n", std::process::id()),
            "the lock file names its new holder"
        );
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tombstones_and_corrupt_demos_keep_their_ids_taken() {
        let _serial = serial();
        let dir = temp_dir("demo-ids");
        let demos = dir.join("skills/reach/demos");
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
        assert_eq!(add(&mut store, "reach", 2.0, 0), Added::Stored(2));
        assert!(store.delete_demo("reach", 2, 1000).unwrap());
        drop(store);

        // The tombstone of 2 is the highest file.
        let (mut store, _) = open(&dir);
        assert_eq!(store.skills["reach"].last_id, 2);
        assert_eq!(add(&mut store, "reach", 3.0, 0), Added::Stored(3));
        drop(store);

        fs::write(demos.join("3.json"), b"{\"x\": [[1, 2").unwrap();
        let (store, anomalies) = open(&dir);
        assert!(
            matches!(&anomalies[..], [Anomaly::Corrupt { path, set_aside, .. }]
                if *path == demos.join("3.json") && *set_aside == demos.join("3.json.corrupt")),
            "{anomalies:?}"
        );
        assert_eq!(names(&demos), ["1.json", "2.trash-1000", "3.json.corrupt"]);
        drop(store);

        // Now only the `.corrupt` file holds 3, and it is not reported again.
        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        assert_eq!(store.skills["reach"].demos.keys().collect::<Vec<_>>(), [&1]);
        assert_eq!(add(&mut store, "reach", 4.0, 0), Added::Stored(4));
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_deleted_demo_is_restorable_until_its_trash_time_and_purged_after() {
        let _serial = serial();
        let dir = temp_dir("trash");
        let demos = dir.join("skills/reach/demos");
        let (mut store, _) = open(&dir);
        for x0 in [1.0, 2.0, 3.0] {
            add(&mut store, "reach", x0, 0);
        }
        // A clock of our own: a week of trash, from an arbitrary start.
        let (t0, trash) = (1_700_000_000, 7 * 86_400);
        assert!(store.delete_demo("reach", 1, t0).unwrap());
        assert!(store.delete_demo("reach", 2, t0).unwrap());
        assert!(
            !store.delete_demo("reach", 1, t0).unwrap(),
            "already deleted"
        );
        assert!(!store.skills["reach"].demos.contains_key(&1));
        let last_second = t0 + trash - 1;
        assert_eq!(
            store.restore_demo("reach", 1, last_second, trash).unwrap(),
            Restore::Restored { samples: 2 }
        );
        assert_eq!(store.skills["reach"].demos[&1], demo(1.0), "back as it was");
        let ask = |store: &mut Store, skill: &str, id| {
            store.restore_demo(skill, id, last_second, trash).unwrap()
        };
        assert_eq!(ask(&mut store, "reach", 1), Restore::NotDeleted);
        assert_eq!(ask(&mut store, "reach", 9), Restore::NeverDeleted);
        assert_eq!(ask(&mut store, "other", 1), Restore::NeverDeleted);
        drop(store);

        // The trash and its times survive a restart; the purge takes what is due only.
        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        assert_eq!(store.skills["reach"].trash, BTreeMap::from([(2, t0)]));
        assert_eq!(store.purge_trash(last_second, trash).unwrap(), []);
        assert_eq!(
            store.purge_trash(t0 + trash, trash).unwrap(),
            [("reach".to_string(), 2)]
        );
        assert_eq!(names(&demos), ["1.json", "2.purged", "3.json"]);
        assert_eq!(ask(&mut store, "reach", 2), Restore::Expired);
        // Past its time, a demo not purged yet is expired too (and purged then).
        assert!(store.delete_demo("reach", 3, t0).unwrap());
        assert_eq!(
            store.restore_demo("reach", 3, t0 + trash, trash).unwrap(),
            Restore::Expired
        );
        assert_eq!(names(&demos), ["1.json", "2.purged", "3.purged"]);
        // Purged ids stay taken, across a restart too.
        assert_eq!(add(&mut store, "reach", 4.0, 0), Added::Stored(4));
        drop(store);
        let (mut store, _) = open(&dir);
        assert_eq!(ask(&mut store, "reach", 3), Restore::Expired);
        assert_eq!(add(&mut store, "reach", 5.0, 0), Added::Stored(5));

        // A demo deleted by a trainer from before the trash is in the trash from loading.
        fs::rename(demos.join("5.json"), demos.join("5.deleted")).unwrap();
        store.skills.get_mut("reach").unwrap().demos.remove(&5);
        drop(store);
        let before = unix_now();
        let (mut store, _) = open(&dir);
        let at = store.skills["reach"].trash[&5];
        assert!(at >= before && at <= unix_now(), "deleted at loading: {at}");
        assert_eq!(
            store.restore_demo("reach", 5, at, trash).unwrap(),
            Restore::Restored { samples: 2 }
        );
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_model_file_written_before_settings_had_smooth_loads_with_smoothing_off() {
        let _serial = serial();
        let dir = temp_dir("model-without-smooth");
        let (mut store, _) = open(&dir);
        assert_eq!(store.add_model("reach", model(-1.0)).unwrap(), 1);
        drop(store);
        // The file as an older trainer wrote it: its settings have no `smooth` key.
        let path = dir.join("skills/reach/models/1.json");
        let mut json: serde_json::Value =
            serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        let removed = json["settings"].as_object_mut().unwrap().remove("smooth");
        assert_eq!(
            removed,
            Some(serde_json::Value::Null),
            "written as null today"
        );
        fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
        let (store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        let (version, loaded) = store.skills["reach"].latest_model.as_ref().unwrap();
        assert_eq!(*version, 1);
        assert_eq!(loaded.info.settings.smooth, None);
        assert_eq!(loaded, &model(-1.0));
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn corrupt_models_keep_their_versions_taken() {
        let _serial = serial();
        let dir = temp_dir("model-versions");
        let models = dir.join("skills/reach/models");
        let (mut store, _) = open(&dir);
        assert_eq!(store.add_model("reach", model(-1.0)).unwrap(), 1);
        assert_eq!(store.add_model("reach", model(-2.0)).unwrap(), 2);
        drop(store);
        fs::write(models.join("2.json"), b"{\"priors\": [").unwrap();
        let (store, anomalies) = open(&dir);
        assert_eq!(anomalies.len(), 1, "{anomalies:?}");
        drop(store);

        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty());
        let reach = &store.skills["reach"];
        assert_eq!(reach.model_versions.iter().collect::<Vec<_>>(), [&1]);
        assert_eq!(
            reach.latest_model,
            Some((1, model(-1.0))),
            "the next valid one"
        );
        assert_eq!(store.add_model("reach", model(-3.0)).unwrap(), 3);
        assert_eq!(names(&models), ["1.json", "2.json.corrupt", "3.json"]);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_the_latest_model_is_held_and_older_ones_are_read_from_disk() {
        let _serial = serial();
        let dir = temp_dir("latest-model");
        let (mut store, _) = open(&dir);
        for v in 1..=50 {
            assert_eq!(store.add_model("reach", model(-(v as f64))).unwrap(), v);
        }
        let reach = &store.skills["reach"];
        assert_eq!(reach.latest_model, Some((50, model(-50.0))), "the one held");
        assert_eq!(reach.model_versions, (1..=50).collect::<BTreeSet<_>>());
        assert_eq!(reach.last_version, 50);

        assert_eq!(
            store.model("reach", Some(7)).unwrap(),
            Some((7, model(-7.0))),
            "read from disk"
        );
        assert_eq!(
            store.model("reach", None).unwrap(),
            Some((50, model(-50.0)))
        );
        assert_eq!(store.model("reach", Some(51)).unwrap(), None);
        assert_eq!(store.model("reach", Some(0)).unwrap(), None);
        assert_eq!(store.model("other", None).unwrap(), None);
        // Reading an old one does not keep it.
        assert_eq!(store.skills["reach"].latest_model.as_ref().unwrap().0, 50);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_old_model_gone_or_corrupt_after_start_is_an_error_not_a_panic() {
        let _serial = serial();
        let dir = temp_dir("old-model-gone");
        let models = dir.join("skills/reach/models");
        let (mut store, _) = open(&dir);
        for v in 1..=3 {
            assert_eq!(store.add_model("reach", model(-(v as f64))).unwrap(), v);
        }
        fs::remove_file(models.join("1.json")).unwrap();
        fs::write(models.join("2.json"), b"{\"priors\": [").unwrap();

        let err = store.model("reach", Some(1)).unwrap_err();
        println!("gone: {err}");
        assert!(
            matches!(&err, StoreError::ModelGone { version: 1, path } if *path == models.join("1.json")),
            "{err:?}"
        );
        assert!(!err.is_unavailable());
        assert!(err.to_string().contains("is gone"), "{err}");

        let err = store.model("reach", Some(2)).unwrap_err();
        println!("corrupt: {err}");
        assert!(
            matches!(&err, StoreError::CorruptModel { version: 2, path, set_aside, .. }
                if *path == models.join("2.json") && *set_aside == models.join("2.json.corrupt")),
            "{err:?}"
        );
        assert!(!err.is_unavailable());
        assert!(err.to_string().contains("renamed to"), "{err}");
        assert_eq!(names(&models), ["2.json.corrupt", "3.json"]);

        // No longer listed; the latest is still served, and versions stay taken.
        assert_eq!(store.model("reach", Some(1)).unwrap(), None);
        assert_eq!(store.model("reach", Some(2)).unwrap(), None);
        let reach = &store.skills["reach"];
        assert_eq!(reach.model_versions.iter().collect::<Vec<_>>(), [&3]);
        assert_eq!(store.model("reach", None).unwrap(), Some((3, model(-3.0))));
        assert_eq!(store.add_model("reach", model(-4.0)).unwrap(), 4);
        drop(store);
        let (store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        assert_eq!(store.skills["reach"].last_version, 4);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_restart_gives_the_same_latest_model_and_versions() {
        let _serial = serial();
        let dir = temp_dir("model-restart");
        let (mut store, _) = open(&dir);
        for v in 1..=5 {
            assert_eq!(store.add_model("reach", model(-(v as f64))).unwrap(), v);
        }
        assert_eq!(store.add_model("other", model(-9.0)).unwrap(), 1);
        let before: Vec<_> = store
            .skills
            .iter()
            .map(|(name, s)| {
                (
                    name.clone(),
                    s.latest_model.clone(),
                    s.model_versions.clone(),
                    s.last_version,
                )
            })
            .collect();
        drop(store);

        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        let after: Vec<_> = store
            .skills
            .iter()
            .map(|(name, s)| {
                (
                    name.clone(),
                    s.latest_model.clone(),
                    s.model_versions.clone(),
                    s.last_version,
                )
            })
            .collect();
        assert_eq!(after, before);
        assert_eq!(
            store.model("reach", Some(2)).unwrap(),
            Some((2, model(-2.0)))
        );
        assert_eq!(store.add_model("reach", model(-6.0)).unwrap(), 6);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn models_written_at_once_take_their_own_versions_and_the_newest_stays_latest() {
        let _serial = serial();
        let dir = temp_dir("model-race");
        let (mut store, _) = open(&dir);
        assert_eq!(store.add_model("reach", model(-1.0)).unwrap(), 1);
        // Two writes reserved before either is published (as two writers without the lock).
        let (v2, p2) = store.reserve_model("reach");
        let (v3, p3) = store.reserve_model("reach");
        assert_eq!((v2, v3), (2, 3));
        assert_eq!(store.skills["reach"].latest_model.as_ref().unwrap().0, 1);
        let written = write_model(&p3, &model(-3.0));
        assert_eq!(
            store
                .publish_model("reach", 3, &p3, model(-3.0), written)
                .unwrap(),
            3
        );
        let written = write_model(&p2, &model(-2.0));
        assert_eq!(
            store
                .publish_model("reach", 2, &p2, model(-2.0), written)
                .unwrap(),
            2
        );
        let reach = &store.skills["reach"];
        assert_eq!(
            reach.latest_model,
            Some((3, model(-3.0))),
            "published late, 2 is not latest"
        );
        assert_eq!(
            reach.model_versions.iter().collect::<Vec<_>>(),
            [&1, &2, &3]
        );
        assert_eq!(
            store.model("reach", Some(2)).unwrap(),
            Some((2, model(-2.0)))
        );
        assert_eq!(store.add_model("reach", model(-4.0)).unwrap(), 4);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn loading_parses_only_the_newest_readable_model() {
        let _serial = serial();
        let dir = temp_dir("model-load");
        let models = dir.join("skills/reach/models");
        let (mut store, _) = open(&dir);
        for v in 1..=4 {
            assert_eq!(store.add_model("reach", model(-(v as f64))).unwrap(), v);
        }
        drop(store);
        // An old corrupt file is not read at start; a corrupt newest falls back to the next.
        fs::write(models.join("1.json"), b"{\"priors\": [").unwrap();
        fs::write(models.join("4.json"), b"{\"priors\": [").unwrap();
        // Not a name the store writes: it only keeps its version taken.
        fs::write(models.join("07.json"), b"{}").unwrap();
        let (mut store, anomalies) = open(&dir);
        assert!(
            matches!(&anomalies[..], [Anomaly::Corrupt { path, set_aside, .. }]
                if *path == models.join("4.json") && *set_aside == models.join("4.json.corrupt")),
            "{anomalies:?}"
        );
        let reach = &store.skills["reach"];
        assert_eq!(reach.latest_model, Some((3, model(-3.0))));
        assert_eq!(
            reach.model_versions.iter().collect::<Vec<_>>(),
            [&1, &2, &3]
        );
        assert_eq!(reach.last_version, 7);
        assert!(
            models.join("1.json").exists(),
            "not parsed, so not set aside"
        );
        assert!(matches!(
            store.model("reach", Some(1)),
            Err(StoreError::CorruptModel { version: 1, .. })
        ));
        assert_eq!(
            names(&models),
            [
                "07.json",
                "1.json.corrupt",
                "2.json",
                "3.json",
                "4.json.corrupt"
            ]
        );
        assert_eq!(store.add_model("reach", model(-8.0)).unwrap(), 8);
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_repeated_request_id_answers_the_first_id_also_after_a_restart() {
        let _serial = serial();
        let dir = temp_dir("request-ids");
        let demos = dir.join("skills/reach/demos");
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 1.0, 7), Added::Stored(1));
        assert_eq!(add(&mut store, "reach", 9.0, 7), Added::Duplicate(1));
        assert_eq!(
            store.skills["reach"].demos[&1],
            demo(1.0),
            "the first demo stays"
        );
        assert_eq!(add(&mut store, "reach", 2.0, 0), Added::Stored(2));
        assert_eq!(
            add(&mut store, "reach", 2.0, 0),
            Added::Stored(3),
            "0 is no request id"
        );
        assert_eq!(add(&mut store, "reach", 4.0, 8), Added::Stored(4));
        assert_eq!(
            add(&mut store, "other", 1.0, 7),
            Added::Stored(1),
            "ids are per skill"
        );
        assert_eq!(
            names(&demos),
            [
                "1.json",
                "1.request",
                "2.json",
                "3.json",
                "4.json",
                "4.request"
            ]
        );
        drop(store);

        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty());
        assert_eq!(add(&mut store, "reach", 9.0, 7), Added::Duplicate(1));
        assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
        // A deleted demo's request is still answered: a retry does not bring it back.
        assert!(store.delete_demo("reach", 4, 1000).unwrap());
        assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
        assert_eq!(add(&mut store, "reach", 5.0, 9), Added::Stored(5));
        drop(store);
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 9.0, 8), Added::Duplicate(4));
        assert_eq!(add(&mut store, "reach", 9.0, 9), Added::Duplicate(5));
        drop(store);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_the_newest_request_ids_are_remembered() {
        let mut requests = RecentRequests::default();
        let count = REMEMBERED_REQUESTS as u64 + 1;
        for id in 1..=count {
            requests.insert(1000 + id, id);
        }
        assert_eq!(requests.id_of(1001), None, "the oldest is forgotten");
        assert_eq!(requests.id_of(1002), Some(2));
        assert_eq!(requests.id_of(1000 + count), Some(count));
        assert_eq!(requests.id_by_request.len(), REMEMBERED_REQUESTS);
    }

    #[test]
    fn loading_reports_what_it_found_and_did() {
        let _serial = serial();
        let dir = temp_dir("anomalies");
        let demos = dir.join("skills/reach/demos");
        let (mut store, _) = open(&dir);
        assert_eq!(add(&mut store, "reach", 1.0, 0), Added::Stored(1));
        assert_eq!(add(&mut store, "unchecked", 1.0, 0), Added::Stored(1));
        drop(store);
        // What crashes and bad disks leave behind.
        fs::write(demos.join(".2.json.tmp"), b"{\"x\": [[1").unwrap();
        fs::write(demos.join("2.request"), b"42\n").unwrap();
        fs::write(demos.join("3.request"), b"forty-two").unwrap();
        fs::remove_file(dir.join("skills/unchecked/skill.json")).unwrap();

        let (mut store, anomalies) = open(&dir);
        let messages: Vec<String> = anomalies.iter().map(|a| a.to_string()).collect();
        assert_eq!(anomalies.len(), 4, "{messages:#?}");
        assert!(anomalies.contains(&Anomaly::PartialWrite(demos.join(".2.json.tmp"))));
        assert!(anomalies.contains(&Anomaly::OrphanRequest {
            path: demos.join("2.request"),
            request_id: 42,
            set_aside: demos.join("2.request.orphan"),
        }));
        assert!(anomalies
            .iter()
            .any(|a| matches!(a, Anomaly::Corrupt { path, set_aside, .. }
            if *path == demos.join("3.request") && *set_aside == demos.join("3.request.corrupt"))));
        assert!(anomalies.contains(&Anomaly::Unchecked(
            dir.join("skills/unchecked/demos/1.json")
        )));
        // Each message says what was done.
        for (message, done) in messages.iter().zip(anomalies.iter().map(|a| match a {
            Anomaly::PartialWrite(_) => "removed".to_string(),
            Anomaly::Corrupt { set_aside, .. } | Anomaly::OrphanRequest { set_aside, .. } => {
                format!("renamed to {}", set_aside.display())
            }
            Anomaly::Unchecked(_) => "left in place".to_string(),
        })) {
            assert!(message.contains(&done), "{message:?} lacks {done:?}");
        }
        assert_eq!(
            names(&demos),
            ["1.json", "2.request.orphan", "3.request.corrupt"]
        );
        assert!(dir.join("skills/unchecked/demos/1.json").exists());
        // 2 and 3 stay taken, and request 42 was never stored.
        assert_eq!(add(&mut store, "reach", 4.0, 42), Added::Stored(4));
        drop(store);
        let (_store, anomalies) = open(&dir);
        assert_eq!(
            anomalies.len(),
            1,
            "only the unchecked demo is reported again"
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    /// A tmpfs mounted on a directory for one test, unmounted when dropped.
    struct Tmpfs {
        dir: PathBuf,
    }

    impl Tmpfs {
        /// `None` (after saying why) where this process may not mount.
        fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
            let reason = match Command::new("mount")
                .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
                .arg(dir)
                .output()
            {
                Ok(out) if out.status.success() => {
                    return Some(Tmpfs {
                        dir: dir.to_path_buf(),
                    })
                }
                Ok(out) => String::from_utf8_lossy(&out.stderr).trim().to_string(),
                Err(e) => format!("mount: {e}"),
            };
            // In CI the disk-fault tests must run: a runner that cannot mount fails them.
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "cannot mount a tmpfs here ({reason})"
            );
            println!("skipped: cannot mount a tmpfs here ({reason})");
            None
        }

        fn remount(&self, mode: &str) {
            let out = Command::new("mount")
                .args(["-o", &format!("remount,{mode}")])
                .arg(&self.dir)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "remount,{mode}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }

    impl Drop for Tmpfs {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.dir).status();
        }
    }

    /// The add failed because the disk refused it with `errno`, and says so.
    fn assert_refused(err: &StoreError, errno: i32, says: &str) {
        assert!(err.is_unavailable(), "{err:?}");
        let (StoreError::Io { source, .. } | StoreError::Rename { source, .. }) = err else {
            unreachable!("unavailable errors carry the OS error")
        };
        assert_eq!(source.raw_os_error(), Some(errno), "{err}");
        assert!(err.to_string().contains(says), "{err}");
    }

    /// A disk-fault test's start: the skills on a tmpfs of their own, the lock file on the
    /// roomy disk, and a store holding demo 1 of "reach". Tests bind the fields in this order,
    /// so that a failing one drops the store, then unmounts, then lets the next test run.
    struct SmallDisk {
        _serial: std::sync::MutexGuard<'static, ()>,
        dir: PathBuf,
        skills: PathBuf,
        disk: Tmpfs,
        /// Where the demos of "reach" are stored.
        demos: PathBuf,
        store: Store,
    }

    impl SmallDisk {
        /// `None` (the test's directory removed) where this process may not mount.
        fn mount(test: &str, size: &str) -> Option<SmallDisk> {
            let serial = serial();
            let dir = temp_dir(test);
            let skills = dir.join("skills");
            fs::create_dir_all(&skills).unwrap();
            let Some(disk) = Tmpfs::mount(&skills, size) else {
                fs::remove_dir_all(&dir).unwrap();
                return None;
            };
            let demos = skills.join("reach/demos");
            let (mut store, _) = open(&dir);
            assert_eq!(add(&mut store, "reach", 1.0, 1), Added::Stored(1));
            Some(SmallDisk {
                _serial: serial,
                dir,
                skills,
                disk,
                demos,
                store,
            })
        }
    }

    #[test]
    fn a_full_disk_fails_the_add_cleanly_and_the_store_keeps_serving() {
        let Some(SmallDisk {
            _serial,
            dir,
            skills,
            disk,
            demos,
            mut store,
        }) = SmallDisk::mount("full-disk", "256k")
        else {
            return;
        };

        let filler_path = skills.join("filler");
        let mut filler = File::create(&filler_path).unwrap();
        let page = vec![0u8; 4096];
        let full = loop {
            if let Err(e) = filler.write_all(&page) {
                break e;
            }
        };
        assert_eq!(full.raw_os_error(), Some(libc::ENOSPC), "{full}");

        // Full: the request id cannot be written.
        let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
        println!("full disk: {err}");
        assert_refused(&err, libc::ENOSPC, "No space left on device");
        assert!(err.to_string().contains(".2.request.tmp"), "{err}");
        assert_eq!(names(&demos), ["1.json", "1.request"]);

        // One page free: the request id fits, the demo does not, and the request id goes.
        let len = filler.metadata().unwrap().len();
        filler.set_len(len.div_ceil(4096) * 4096 - 4096).unwrap();
        let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
        println!("one page free: {err}");
        assert_refused(&err, libc::ENOSPC, "No space left on device");
        assert!(err.to_string().contains(".2.json.tmp"), "{err}");
        assert_eq!(names(&demos), ["1.json", "1.request"]);

        // A new skill cannot even get its skill.json, and is not made up in memory.
        let err = store.add_demo("other", &meta(), demo(1.0), 0).unwrap_err();
        println!("new skill on a full disk: {err}");
        assert_refused(&err, libc::ENOSPC, "the disk is full");
        assert!(!store.skills.contains_key("other"));

        // Nothing changed in memory; the earlier demo is served.
        let reach = &store.skills["reach"];
        assert_eq!(reach.last_id, 1);
        assert_eq!(reach.demos.len(), 1);
        assert_eq!(reach.demos[&1], demo(1.0));
        assert_eq!(reach.requests.id_of(2), None);

        // Space again: the retry gets the next id, not a gap and not a duplicate.
        drop(filler);
        fs::remove_file(&filler_path).unwrap();
        assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Stored(2));
        drop(store);
        let (mut store, anomalies) = open(&dir);
        assert!(anomalies.is_empty(), "{anomalies:?}");
        assert_eq!(store.skills["reach"].demos.len(), 2);
        assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Duplicate(2));
        drop(store);
        drop(disk);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_read_only_disk_fails_the_add_cleanly() {
        let Some(SmallDisk {
            _serial,
            dir,
            disk,
            demos,
            mut store,
            ..
        }) = SmallDisk::mount("read-only", "1m")
        else {
            return;
        };
        assert_eq!(store.add_model("reach", model(-1.0)).unwrap(), 1);

        disk.remount("ro");
        let err = store.add_demo("reach", &meta(), demo(2.0), 2).unwrap_err();
        println!("read-only disk: {err}");
        assert_refused(&err, libc::EROFS, "Read-only file system");
        let err = store.add_model("reach", model(-2.0)).unwrap_err();
        println!("read-only disk, model: {err}");
        assert_refused(&err, libc::EROFS, "remount it read-write");
        let err = store.add_demo("other", &meta(), demo(1.0), 0).unwrap_err();
        assert_refused(&err, libc::EROFS, "Read-only file system");
        assert!(!store.skills.contains_key("other"));
        let reach = &store.skills["reach"];
        assert_eq!((reach.last_id, reach.last_version), (1, 1));
        assert_eq!(reach.demos[&1], demo(1.0));

        disk.remount("rw");
        assert_eq!(names(&demos), ["1.json", "1.request"]);
        assert_eq!(add(&mut store, "reach", 2.0, 2), Added::Stored(2));
        assert_eq!(store.add_model("reach", model(-2.0)).unwrap(), 2);
        drop(store);
        drop(disk);
        fs::remove_dir_all(&dir).unwrap();
    }
}
