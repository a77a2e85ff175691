//! Every byte from the network is hostile: each zenoh callback runs its body through the
//! service guard ([`skillspring_service::guard`]: sizes checked against a [`Limit`] before
//! decoding, panics turned into `Internal` replies or counted drops, drops counted and logged
//! at most once a second per reason). What is the reproducer's own is here: why an input is
//! dropped, and the limit of each key.

// `Limit` for config.rs, `quiet_caught_panics` for main.rs.
pub use skillspring_service::guard::{quiet_caught_panics, Limit};

/// A limit of `bytes` on `what` that no flag changes.
const fn fixed(what: &'static str, bytes: usize) -> Limit {
    Limit {
        what,
        bytes,
        flag: None,
    }
}

/// A frame pose: D <= 3, so one is under 200 bytes.
pub const FRAME_LIMIT: Limit = fixed("a frame pose", 1024);
/// A sample of a pose source (`stream:`, `ros2:`, `robot:`): a ROS 2 `TFMessage` carries every
/// transform of a tree, so the ROS 2 bound, not a frame pose's.
pub const SOURCE_LIMIT: Limit = fixed(
    "a pose source's sample",
    skillspring_ingest::ros2::MAX_PAYLOAD,
);
/// A control query (the largest, `SelectSkill`, carries a skill name).
pub const CONTROL_LIMIT: Limit = fixed("a control query", 4096);
/// An error reply to one of the reproducer's own queries (only logged).
pub const ERROR_REPLY_LIMIT: Limit = fixed("an error reply", 4096);
/// Default of `--max-model-bytes`.
pub const DEFAULT_MAX_MODEL_BYTES: usize = 64 << 20;

/// The model publications (and replies) a reproducer decodes at most.
pub fn model_limit(bytes: usize) -> Limit {
    Limit {
        what: "a model",
        bytes,
        flag: Some("--max-model-bytes"),
    }
}

skillspring_service::drop_reasons! {
    /// Why an input was dropped.
    pub enum DropReason, counted in DropCounts, logged as "dropped" {
        /// Over its key's [`Limit`].
        Oversized => oversized: "oversized",
        /// Not the message its key carries (schema, bytes).
        Undecodable => undecodable: "undecodable",
        /// Decoded, but refused: a pose that is not a frame, a model the loop cannot run.
        Invalid => invalid: "invalid",
        /// A pose for a frame this reproducer does not follow.
        UnknownFrame => unknown_frames: "unknown frame",
        /// Its handler panicked.
        Panic => panics: "panic",
        /// A model that does not match the reproducer's binding (`accept`).
        RefusedModel => refused_models: "refused model",
    }
}

/// Inputs dropped, by reason, shared by every callback.
pub type DropCounters = skillspring_service::guard::DropCounters<DropReason>;

#[cfg(test)]
mod tests {
    use super::*;
    use skillspring_proto::wire::{ErrorCode, ErrorReply};
    use zenoh::bytes::ZBytes;

    #[test]
    fn payloads_over_their_limit_are_refused_with_the_limit_named() {
        assert_eq!(FRAME_LIMIT.check(1024), Ok(()));
        let e = FRAME_LIMIT.check(1025).unwrap_err();
        assert_eq!(
            e.to_string(),
            "a frame pose of 1025 bytes is over the limit of 1024 bytes"
        );
        assert!(CONTROL_LIMIT.check(4096).is_ok() && CONTROL_LIMIT.check(4097).is_err());
        let reply = ErrorReply::from(model_limit(1 << 20).check(3 << 20).unwrap_err());
        assert_eq!(reply.code, ErrorCode::TooLarge);
        assert_eq!(
            reply.message,
            "a model of 3145728 bytes is over the limit of 1048576 bytes (--max-model-bytes)"
        );
        // Checked on the payload's length, before any decoding.
        let payload = ZBytes::from(vec![0u8; 5000]);
        assert!(CONTROL_LIMIT.check_payload(Some(&payload)).is_err());
        assert!(CONTROL_LIMIT.check_payload(None).is_ok());
    }
}
