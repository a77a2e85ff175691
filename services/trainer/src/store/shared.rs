//! The store as the trainer's tasks share it: one lock, never held across a write.

use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use skillspring_proto::{Demo, ModelFile};

use super::models::write_model;
use super::{Added, Admission, AdmitError, SkillMeta, Store, StoreError};
use crate::config::Limits;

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
