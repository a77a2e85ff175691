//! Loading a skill's directory at start, and what it found wrong and did about it.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use skillspring_proto::{Demo, ModelFile};

use super::disk::{
    io, list_dir, numbered, quarantine, read_json, read_request_id, rename, sync_dir, with_suffix,
};
use super::trash::unix_now;
use super::{Skill, SkillMeta, StoreError};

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

/// Loads one skill's directory: its metadata, demos (the trash and purges finished), request
/// ids and models, each step reporting what it found wrong.
pub(super) fn load_skill(dir: &Path, anomalies: &mut Vec<Anomaly>) -> Result<Skill, StoreError> {
    let mut skill = Skill {
        meta: load_meta(dir, anomalies)?,
        ..Skill::default()
    };
    let demos_dir = dir.join("demos");
    let files = DemoFiles::list(&demos_dir, &mut skill, anomalies)?;
    trash_legacy_deleted(&demos_dir, &files.legacy_deleted, &mut skill)?;
    finish_purges(&demos_dir, &mut skill)?;
    load_demos(&demos_dir, &files.demos, &mut skill, anomalies)?;
    load_requests(&demos_dir, &files, &mut skill, anomalies)?;
    load_models(&dir.join("models"), &mut skill, anomalies)?;
    Ok(skill)
}

/// `skill.json`, if it is there and parses (else it is set aside).
fn load_meta(dir: &Path, anomalies: &mut Vec<Anomaly>) -> Result<Option<SkillMeta>, StoreError> {
    list_dir(dir, anomalies)?; // only for the `.tmp` of skill.json
    let meta_path = dir.join("skill.json");
    if !meta_path.exists() {
        return Ok(None);
    }
    match read_json::<SkillMeta>(&meta_path)? {
        Ok(m) => Ok(Some(m)),
        Err(reason) => quarantine(&meta_path, reason, anomalies).map(|()| None),
    }
}

/// The ids of `demos/`'s files, by kind.
#[derive(Default)]
struct DemoFiles {
    /// `<id>.json`.
    demos: BTreeSet<u64>,
    /// In the trash, purged, or deleted before the trash.
    deleted: BTreeSet<u64>,
    /// `<id>.deleted`, from before the trash.
    legacy_deleted: BTreeSet<u64>,
    /// `<id>.json.corrupt`, from an earlier load.
    set_aside: BTreeSet<u64>,
    /// `<id>.request`.
    requests: BTreeSet<u64>,
}

impl DemoFiles {
    /// Lists `demos_dir`, taking every id found and noting the trash and the purged in `skill`.
    fn list(
        demos_dir: &Path,
        skill: &mut Skill,
        anomalies: &mut Vec<Anomaly>,
    ) -> Result<DemoFiles, StoreError> {
        let mut files = DemoFiles::default();
        for name in list_dir(demos_dir, anomalies)? {
            let Some((id, kind)) = numbered(&name) else {
                continue;
            };
            skill.last_id = skill.last_id.max(id);
            if let Some(at) = kind.strip_prefix("trash-").and_then(|t| t.parse().ok()) {
                skill.trash.insert(id, at);
                files.deleted.insert(id);
                continue;
            }
            match kind {
                "json" => files.demos.insert(id),
                "deleted" => files.legacy_deleted.insert(id) && files.deleted.insert(id),
                "purged" => skill.purged.insert(id) && files.deleted.insert(id),
                "json.corrupt" => files.set_aside.insert(id),
                "request" => files.requests.insert(id),
                _ => false,
            };
        }
        Ok(files)
    }
}

/// Puts the demos deleted by a trainer from before the trash into the trash, as deleted now.
fn trash_legacy_deleted(
    demos_dir: &Path,
    legacy_deleted: &BTreeSet<u64>,
    skill: &mut Skill,
) -> Result<(), StoreError> {
    let now = unix_now();
    for &id in legacy_deleted {
        let to = demos_dir.join(format!("{id}.trash-{now}"));
        rename(&demos_dir.join(format!("{id}.deleted")), &to)?;
        skill.trash.insert(id, now);
    }
    if !legacy_deleted.is_empty() {
        sync_dir(demos_dir)?;
    }
    Ok(())
}

/// A purge cut short by a crash leaves both `.purged` and `.trash-<t>`: the purge is done.
fn finish_purges(demos_dir: &Path, skill: &mut Skill) -> Result<(), StoreError> {
    for &id in &skill.purged {
        if let Some(at) = skill.trash.remove(&id) {
            let path = demos_dir.join(format!("{id}.trash-{at}"));
            fs::remove_file(&path).map_err(io("remove", &path))?;
        }
    }
    Ok(())
}

/// Reads the demos `ids`, setting aside those that do not parse; none is served without
/// skill.json.
fn load_demos(
    demos_dir: &Path,
    ids: &BTreeSet<u64>,
    skill: &mut Skill,
    anomalies: &mut Vec<Anomaly>,
) -> Result<(), StoreError> {
    for &id in ids {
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
    Ok(())
}

/// Remembers the request ids of the demos stored or deleted, and sets aside the orphans.
fn load_requests(
    demos_dir: &Path,
    files: &DemoFiles,
    skill: &mut Skill,
    anomalies: &mut Vec<Anomaly>,
) -> Result<(), StoreError> {
    // In demo id order, so the newest are the ones remembered.
    for &id in &files.requests {
        let path = demos_dir.join(format!("{id}.request"));
        let request_id = match read_request_id(&path)? {
            Ok(r) => r,
            Err(reason) => {
                quarantine(&path, reason, anomalies)?;
                continue;
            }
        };
        if skill.demos.contains_key(&id) || files.deleted.contains(&id) {
            skill.requests.insert(request_id, id);
        } else if !files.demos.contains(&id) && !files.set_aside.contains(&id) {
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
    Ok(())
}

/// Takes every model version found and parses only the newest readable model: the older ones
/// are read when asked for.
fn load_models(
    models_dir: &Path,
    skill: &mut Skill,
    anomalies: &mut Vec<Anomaly>,
) -> Result<(), StoreError> {
    for name in list_dir(models_dir, anomalies)? {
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
    // Newest first, down to the first that parses.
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
    Ok(())
}
