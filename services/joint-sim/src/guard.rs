//! Every byte from the network is hostile: the push queryable runs its handler through the
//! service guard ([`skillspring_service::guard`]: sizes checked before parsing, panics turned
//! into `Internal` replies, refusals counted and logged at most once a second per reason).
//! What is joint-sim's own is here: why a push query is refused, and how large one may be.

use skillspring_service::guard::Limit;
// For main.rs, which installs the hook at start.
pub use skillspring_service::guard::quiet_caught_panics;

/// Largest push query: a push is about 60 bytes of JSON.
pub const PUSH_LIMIT: Limit = Limit {
    what: "a push",
    bytes: 4096,
    flag: None,
};

skillspring_service::drop_reasons! {
    /// Why a query was refused.
    pub enum DropReason, counted in DropCounts, logged as "refused" {
        /// Over its limit.
        Oversized => oversized: "oversized",
        /// Not a push (JSON, fields, numbers out of range).
        Undecodable => undecodable: "undecodable",
        /// The loop's push queue was full.
        QueueFull => queue_full: "queue full",
        /// Its handler panicked.
        Panic => panics: "panic",
    }
}

/// Queries refused, by reason.
pub type DropCounters = skillspring_service::guard::DropCounters<DropReason>;

#[cfg(test)]
mod tests {
    use super::*;
    use skillspring_proto::wire::{ErrorCode, ErrorReply};

    #[test]
    fn sizes_over_the_limit_are_refused_as_too_large_with_the_limit_named() {
        assert_eq!(PUSH_LIMIT.check(PUSH_LIMIT.bytes), Ok(()));
        let reply = ErrorReply::from(PUSH_LIMIT.check(5000).unwrap_err());
        assert_eq!(reply.code, ErrorCode::TooLarge);
        assert_eq!(
            reply.message,
            "a push of 5000 bytes is over the limit of 4096 bytes"
        );
    }
}
