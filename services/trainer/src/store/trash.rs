//! The trash: a deleted demo is restorable until its trash time, then purged.

use std::fs;

use skillspring_proto::Demo;

use super::disk::{io, read_json, rename, sync_dir, write_durably};
use super::{Store, StoreError};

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

impl Store {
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
}
