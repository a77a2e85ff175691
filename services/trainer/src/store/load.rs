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

pub(super) fn load_skill(dir: &Path, anomalies: &mut Vec<Anomaly>) -> Result<Skill, StoreError> {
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
