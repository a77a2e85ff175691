//! The request ids a skill remembers, for answering a retried add with the first one's id.

use std::collections::{BTreeMap, HashMap};

/// How many request ids of a skill are remembered for answering retried adds.
pub const REMEMBERED_REQUESTS: usize = 4096;

/// The request ids of a skill's newest adds (demo id by request id), at most
/// [`REMEMBERED_REQUESTS`] of them: the oldest demo's is forgotten first.
#[derive(Debug, Clone, Default)]
pub(crate) struct RecentRequests {
    pub(super) id_by_request: HashMap<u64, u64>,
    pub(super) request_by_id: BTreeMap<u64, u64>,
}

impl RecentRequests {
    pub(super) fn id_of(&self, request_id: u64) -> Option<u64> {
        self.id_by_request.get(&request_id).copied()
    }

    pub(super) fn insert(&mut self, request_id: u64, id: u64) {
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
