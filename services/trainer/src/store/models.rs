//! Models: each skill's versions, of which only the latest is held in memory.

use std::io;
use std::path::{Path, PathBuf};

use skillspring_proto::ModelFile;

use super::disk::{create_dir_durably, exists, read_json, rename, with_suffix, write_durably};
use super::{Store, StoreError};

/// Writes a model file durably, creating its directory.
pub(super) fn write_model(path: &Path, model: &ModelFile) -> Result<(), StoreError> {
    create_dir_durably(path.parent().expect("model paths have a parent"))?;
    write_durably(path, &serde_json::to_vec(model).expect("plain data"))
}

impl Store {
    /// Stores a model as the skill's next version and returns that version. On error nothing
    /// changes in memory and nothing written is left behind.
    pub fn add_model(&mut self, skill: &str, model: ModelFile) -> Result<u64, StoreError> {
        let (version, path) = self.reserve_model(skill);
        let written = write_model(&path, &model);
        self.publish_model(skill, version, &path, model, written)
    }

    /// Takes `skill`'s next model version (above every stored and pending one) and its path.
    pub(super) fn reserve_model(&mut self, skill: &str) -> (u64, PathBuf) {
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
    pub(super) fn publish_model(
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
