//! Durable storage of demonstrations and models, one directory per skill:
//!
//! ```text
//! DATA/skills/<skill>/skill.json            dt, frame names, dimensions (first demo fixes them)
//! DATA/skills/<skill>/demos/<id>.json       one demo (the demos file's `Demo` form)
//! DATA/skills/<skill>/demos/<id>.deleted    a deleted demo (kept so that ids are never reused)
//! DATA/skills/<skill>/models/<version>.json a model file
//! ```
//!
//! Every file is written to a temporary name, fsynced, renamed into place and the directory
//! fsynced, so a crash leaves either the old state or the new, plus at most a `.tmp` file,
//! which loading reports and removes. A file that does not parse is reported, renamed to
//! `.corrupt` and never served.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skillspring_proto::{Demo, ModelFile};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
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
    /// Highest id ever given (deleted ones included).
    pub last_id: u64,
    /// Models by version.
    pub models: BTreeMap<u64, ModelFile>,
}

/// What loading found wrong (reported in the log, never served).
#[derive(Debug, Clone, PartialEq)]
pub enum Anomaly {
    PartialWrite(PathBuf),
    Corrupt { path: PathBuf, reason: String },
}

/// The data directory.
#[derive(Debug)]
pub struct Store {
    root: PathBuf,
    pub skills: BTreeMap<String, Skill>,
}

/// Writes `bytes` to `path` durably: temporary file, fsync, rename, fsync of the directory.
pub fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().expect("store paths have a parent");
    fs::create_dir_all(dir).map_err(io(dir))?;
    let name = path
        .file_name()
        .expect("store paths have a name")
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.tmp"));
    {
        let mut f = File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io(path))?;
    File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
}

fn numbered(path: &Path, ext: &str) -> Option<u64> {
    let name = path.file_name()?.to_str()?;
    name.strip_suffix(ext)?.parse().ok()
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, String> {
    let text = fs::read_to_string(path).map_err(|e| e.to_string())?;
    serde_json::from_str(&text).map_err(|e| e.to_string())
}

impl Store {
    /// Opens (creating) the data directory and loads every skill.
    pub fn open(root: &Path) -> Result<(Store, Vec<Anomaly>), StoreError> {
        let skills_dir = root.join("skills");
        fs::create_dir_all(&skills_dir).map_err(io(&skills_dir))?;
        let mut store = Store {
            root: root.to_path_buf(),
            skills: BTreeMap::new(),
        };
        let mut anomalies = Vec::new();
        for entry in fs::read_dir(&skills_dir).map_err(io(&skills_dir))? {
            let entry = entry.map_err(io(&skills_dir))?;
            let name = entry.file_name().to_string_lossy().to_string();
            if !entry.path().is_dir()
                || skillspring_proto::keys::check_name("skill", &name).is_err()
            {
                continue;
            }
            let skill = Self::load_skill(&entry.path(), &mut anomalies)?;
            store.skills.insert(name, skill);
        }
        Ok((store, anomalies))
    }

    fn quarantine(path: &Path, reason: String, anomalies: &mut Vec<Anomaly>) {
        let mut corrupt = path.as_os_str().to_owned();
        corrupt.push(".corrupt");
        let _ = fs::rename(path, &corrupt);
        anomalies.push(Anomaly::Corrupt {
            path: path.to_path_buf(),
            reason,
        });
    }

    fn load_skill(dir: &Path, anomalies: &mut Vec<Anomaly>) -> Result<Skill, StoreError> {
        let mut skill = Skill::default();
        let meta_path = dir.join("skill.json");
        if meta_path.exists() {
            match read_json::<SkillMeta>(&meta_path) {
                Ok(m) => skill.meta = Some(m),
                Err(reason) => Self::quarantine(&meta_path, reason, anomalies),
            }
        }
        for (sub, ext) in [("demos", ".json"), ("models", ".json")] {
            let d = dir.join(sub);
            if !d.exists() {
                continue;
            }
            for entry in fs::read_dir(&d).map_err(io(&d))? {
                let path = entry.map_err(io(&d))?.path();
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().to_string())
                    .unwrap_or_default();
                if name.ends_with(".tmp") {
                    let _ = fs::remove_file(&path);
                    anomalies.push(Anomaly::PartialWrite(path));
                    continue;
                }
                if let Some(id) = numbered(&path, ".deleted") {
                    skill.last_id = skill.last_id.max(id);
                    continue;
                }
                let Some(n) = numbered(&path, ext) else {
                    continue;
                };
                if sub == "demos" {
                    skill.last_id = skill.last_id.max(n);
                    match read_json::<Demo>(&path) {
                        Ok(demo) => {
                            skill.demos.insert(n, demo);
                        }
                        Err(reason) => Self::quarantine(&path, reason, anomalies),
                    }
                } else {
                    match read_json::<ModelFile>(&path) {
                        Ok(model) => {
                            skill.models.insert(n, model);
                        }
                        Err(reason) => Self::quarantine(&path, reason, anomalies),
                    }
                }
            }
        }
        if skill.meta.is_none() && !skill.demos.is_empty() {
            // skill.json is written before the first demo; without it the demos cannot be
            // checked against each other, so they are not served.
            for id in skill.demos.keys() {
                anomalies.push(Anomaly::Corrupt {
                    path: dir.join("demos").join(format!("{id}.json")),
                    reason: "skill.json is missing".into(),
                });
            }
            skill.demos.clear();
        }
        Ok(skill)
    }

    fn skill_dir(&self, skill: &str) -> PathBuf {
        self.root.join("skills").join(skill)
    }

    /// Stores a demo (and the skill's metadata if it is the first) and returns its id.
    pub fn add_demo(
        &mut self,
        skill: &str,
        meta: &SkillMeta,
        demo: Demo,
    ) -> Result<u64, StoreError> {
        let dir = self.skill_dir(skill);
        let entry = self.skills.entry(skill.to_string()).or_default();
        if entry.meta.is_none() {
            write_durably(
                &dir.join("skill.json"),
                &serde_json::to_vec(meta).expect("plain data"),
            )?;
            entry.meta = Some(meta.clone());
        }
        let id = entry.last_id + 1;
        let path = dir.join("demos").join(format!("{id}.json"));
        write_durably(&path, &serde_json::to_vec(&demo).expect("plain data"))?;
        entry.last_id = id;
        entry.demos.insert(id, demo);
        Ok(id)
    }

    /// Deletes a demo; `false` when there is none with that id.
    pub fn delete_demo(&mut self, skill: &str, id: u64) -> Result<bool, StoreError> {
        let dir = self.skill_dir(skill).join("demos");
        let Some(entry) = self.skills.get_mut(skill) else {
            return Ok(false);
        };
        if !entry.demos.contains_key(&id) {
            return Ok(false);
        }
        let from = dir.join(format!("{id}.json"));
        let to = dir.join(format!("{id}.deleted"));
        fs::rename(&from, &to).map_err(io(&from))?;
        File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(io(&dir))?;
        entry.demos.remove(&id);
        Ok(true)
    }

    /// Stores a model as the skill's next version and returns that version.
    pub fn add_model(&mut self, skill: &str, model: ModelFile) -> Result<u64, StoreError> {
        let dir = self.skill_dir(skill).join("models");
        let entry = self.skills.entry(skill.to_string()).or_default();
        let version = entry.models.keys().next_back().copied().unwrap_or(0) + 1;
        write_durably(
            &dir.join(format!("{version}.json")),
            &serde_json::to_vec(&model).expect("plain data"),
        )?;
        entry.models.insert(version, model);
        Ok(version)
    }
}
