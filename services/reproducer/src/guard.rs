//! Every byte from the network is hostile: each zenoh callback runs its body through here. A
//! payload's size is checked against its key's [`Limit`] before it is decoded; a panic in a
//! handler becomes an `Internal` error reply (a query) or a counted drop (a publication)
//! instead of unwinding into zenoh's receive thread; every drop is counted by reason and
//! logged at most once a second per reason, so that a flood cannot flood the log too (the
//! panic hook stays quiet for the panics caught here: [`quiet_caught_panics`]).

use std::any::Any;
use std::cell::{Cell, RefCell};
use std::fmt::Display;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};

use skillspring_proto::link::error_reply;
use skillspring_proto::shm::monotonic_ns;
use skillspring_proto::wire::{ErrorCode, ErrorReply};
use zenoh::bytes::ZBytes;

/// A frame pose: D <= 3, so one is under 200 bytes.
pub const FRAME_LIMIT: Limit = Limit {
    what: "a frame pose",
    bytes: 1024,
    flag: None,
};
/// A control query (the largest, `SelectSkill`, carries a skill name).
pub const CONTROL_LIMIT: Limit = Limit {
    what: "a control query",
    bytes: 4096,
    flag: None,
};
/// An error reply to one of the reproducer's own queries (only logged).
pub const ERROR_REPLY_LIMIT: Limit = Limit {
    what: "an error reply",
    bytes: 4096,
    flag: None,
};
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

/// The largest payload accepted on one key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limit {
    pub what: &'static str,
    pub bytes: usize,
    /// The flag that sets it, if one does.
    pub flag: Option<&'static str>,
}

/// A payload over its key's limit (never decoded).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} of {size} bytes is over the limit of {limit} bytes{}", flag.map(|f| format!(" ({f})")).unwrap_or_default())]
pub struct Oversized {
    pub what: &'static str,
    pub size: usize,
    pub limit: usize,
    pub flag: Option<&'static str>,
}

impl Limit {
    pub fn check(&self, size: usize) -> Result<(), Oversized> {
        if size <= self.bytes {
            return Ok(());
        }
        Err(Oversized {
            what: self.what,
            size,
            limit: self.bytes,
            flag: self.flag,
        })
    }

    /// [`Limit::check`] of a zenoh payload (its length, without copying it).
    pub fn check_payload(&self, payload: Option<&ZBytes>) -> Result<(), Oversized> {
        self.check(payload.map_or(0, ZBytes::len))
    }
}

impl From<Oversized> for ErrorReply {
    fn from(e: Oversized) -> ErrorReply {
        error_reply(ErrorCode::TooLarge, e.to_string())
    }
}

/// Why an input was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// Over its key's [`Limit`].
    Oversized,
    /// Not the message its key carries (schema, bytes).
    Undecodable,
    /// Decoded, but refused: a pose that is not a frame, a model the loop cannot run.
    Invalid,
    /// A pose for a frame this reproducer does not follow.
    UnknownFrame,
    /// Its handler panicked.
    Panic,
    /// A model that does not match the reproducer's binding (`accept`).
    RefusedModel,
}

impl DropReason {
    const COUNT: usize = 6;

    fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            DropReason::Oversized => "oversized",
            DropReason::Undecodable => "undecodable",
            DropReason::Invalid => "invalid",
            DropReason::UnknownFrame => "unknown frame",
            DropReason::Panic => "panic",
            DropReason::RefusedModel => "refused model",
        }
    }
}

/// The drop counters at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DropCounts {
    pub oversized: u64,
    pub undecodable: u64,
    pub invalid: u64,
    pub unknown_frames: u64,
    pub panics: u64,
    pub refused_models: u64,
}

impl DropCounts {
    /// One info line with every counter.
    pub fn log(&self, message: &str) {
        tracing::info!(
            oversized = self.oversized,
            undecodable = self.undecodable,
            invalid = self.invalid,
            unknown_frames = self.unknown_frames,
            panics = self.panics,
            refused_models = self.refused_models,
            "{message}"
        );
    }
}

/// Inputs dropped, by reason, shared by every callback; with the time each reason may be
/// logged again.
#[derive(Debug, Default)]
pub struct DropCounters {
    counts: [AtomicU64; DropReason::COUNT],
    /// Milliseconds (monotonic clock) before which this reason is not logged again.
    quiet_until_ms: [AtomicU64; DropReason::COUNT],
}

/// At most one log line per reason in this many milliseconds.
const LOG_EVERY_MS: u64 = 1000;

impl DropCounters {
    /// Counts a dropped input and logs why (warn), unless this reason was logged less than a
    /// second ago.
    pub fn count(&self, reason: DropReason, key: &str, why: impl Display) {
        if let Some(total) = self.record(reason, monotonic_ns() / 1_000_000) {
            tracing::warn!(
                %key,
                total,
                "dropped ({}): {why} (one such line a second at most)",
                reason.name()
            );
        }
    }

    /// Counts one drop at `now_ms`; the total so far if this one is to be logged.
    fn record(&self, reason: DropReason, now_ms: u64) -> Option<u64> {
        let i = reason.index();
        let total = self.counts[i].fetch_add(1, Ordering::Relaxed) + 1;
        let quiet_until = self.quiet_until_ms[i].load(Ordering::Relaxed);
        // Of racing callers, only the one whose exchange succeeds logs.
        let log = now_ms >= quiet_until
            && self.quiet_until_ms[i]
                .compare_exchange(
                    quiet_until,
                    now_ms + LOG_EVERY_MS,
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                )
                .is_ok();
        log.then_some(total)
    }

    pub fn get(&self, reason: DropReason) -> u64 {
        self.counts[reason.index()].load(Ordering::Relaxed)
    }

    pub fn snapshot(&self) -> DropCounts {
        DropCounts {
            oversized: self.get(DropReason::Oversized),
            undecodable: self.get(DropReason::Undecodable),
            invalid: self.get(DropReason::Invalid),
            unknown_frames: self.get(DropReason::UnknownFrame),
            panics: self.get(DropReason::Panic),
            refused_models: self.get(DropReason::RefusedModel),
        }
    }

    /// Runs a subscriber's handler for a publication on `key`: a panic drops the publication
    /// (counted, logged) and the subscriber keeps receiving.
    pub fn receive(&self, key: &str, handler: impl FnOnce()) {
        if let Err(panicked) = caught(handler) {
            let message = format!("internal error handling {key}: {}", panicked.message);
            self.count(DropReason::Panic, key, panicked.located(&message));
        }
    }

    /// Runs a query's handler for `key`: a panic becomes an `Internal` error reply (counted,
    /// logged), so the querier hears why and the queryable keeps answering.
    pub fn answer<T>(
        &self,
        key: &str,
        handler: impl FnOnce() -> Result<T, ErrorReply>,
    ) -> Result<T, ErrorReply> {
        caught(handler).unwrap_or_else(|panicked| {
            let message = format!("internal error handling {key}: {}", panicked.message);
            // The querier hears what went wrong; the log also says where.
            self.count(DropReason::Panic, key, panicked.located(&message));
            Err(error_reply(ErrorCode::Internal, message))
        })
    }
}

thread_local! {
    /// Set while a guarded handler runs on this thread.
    static GUARDED: Cell<bool> = const { Cell::new(false) };
    /// Where the last caught panic on this thread happened (written by the hook).
    static PANIC_LOCATION: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Makes the panic hook quiet for the panics the guard catches: [`DropCounters`] logs those
/// (at most once a second per reason, with where they happened), so that a flood of inputs
/// that make a handler panic cannot flood stderr. Every other panic (the loop thread's, a
/// task's) still goes to the previous hook. Called once, at start.
pub fn quiet_caught_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if GUARDED.try_with(Cell::get).unwrap_or(false) {
            let location = info.location().map(|l| l.to_string());
            let _ = PANIC_LOCATION.try_with(|p| *p.borrow_mut() = location);
        } else {
            previous(info);
        }
    }));
}

/// A caught panic: its message, and where it happened (if the quiet hook saw it).
#[derive(Debug)]
struct Panicked {
    message: String,
    location: Option<String>,
}

impl Panicked {
    fn located(&self, message: &str) -> String {
        match &self.location {
            Some(at) => format!("{message} (at {at})"),
            None => message.to_string(),
        }
    }
}

/// Runs `f`, turning a panic into its message. What `f` touched is shared only through
/// atomics and poison-tolerant mutexes (`unwrap_or_else(|p| p.into_inner())`), whose state
/// stays consistent when a holder unwinds: hence `AssertUnwindSafe`.
fn caught<R>(f: impl FnOnce() -> R) -> Result<R, Panicked> {
    let outer = GUARDED.with(|g| g.replace(true));
    let result = catch_unwind(AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(outer));
    result.map_err(|payload| Panicked {
        message: panic_message(payload.as_ref()),
        location: PANIC_LOCATION.with(|p| p.borrow_mut().take()),
    })
}

fn panic_message(payload: &(dyn Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panicking_query_handler_yields_an_internal_error_reply() {
        let drops = DropCounters::default();
        let reply: Result<(), ErrorReply> = drops.answer("skill/reproducer/r/control", || {
            panic!("index out of bounds")
        });
        assert_eq!(
            reply,
            Err(ErrorReply {
                code: ErrorCode::Internal,
                message: "internal error handling skill/reproducer/r/control: index out of bounds"
                    .into(),
            })
        );
        assert_eq!(drops.get(DropReason::Panic), 1);
        // A handler that returns is passed through, and counts nothing.
        assert_eq!(drops.answer("k", || Ok::<_, ErrorReply>(7)), Ok(7));
        let refused = error_reply(ErrorCode::BadRequest, "no");
        assert_eq!(
            drops.answer("k", || Err::<(), _>(refused.clone())),
            Err(refused)
        );
        assert_eq!(drops.get(DropReason::Panic), 1);
    }

    #[test]
    fn a_panicking_subscriber_handler_is_a_counted_drop() {
        let drops = DropCounters::default();
        let n = 42;
        drops.receive("skill/frames/reach/goal", || panic!("bad pose {n}"));
        drops.receive("skill/frames/reach/goal", || panic!("again"));
        let mut ran = false;
        drops.receive("skill/frames/reach/goal", || ran = true);
        assert!(ran);
        assert_eq!(
            drops.snapshot(),
            DropCounts {
                panics: 2,
                ..Default::default()
            }
        );
    }

    #[test]
    fn the_quiet_hook_keeps_where_a_caught_panic_happened() {
        quiet_caught_panics();
        let panicked = caught(|| panic!("deep inside")).unwrap_err();
        assert_eq!(panicked.message, "deep inside");
        let located = panicked.located("internal error handling k: deep inside");
        assert!(
            located.starts_with("internal error handling k: deep inside (at ")
                && located.contains("guard.rs"),
            "{located}"
        );
        // Outside a guard the thread is not marked: other panics reach the previous hook.
        assert!(!GUARDED.with(Cell::get));
    }

    #[test]
    fn a_poisoned_mutex_is_still_usable_after_a_caught_panic() {
        let drops = DropCounters::default();
        let state = std::sync::Mutex::new(1);
        drops.receive("k", || {
            let _held = state.lock().unwrap_or_else(|p| p.into_inner());
            panic!("while holding the lock");
        });
        assert_eq!(*state.lock().unwrap_or_else(|p| p.into_inner()), 1);
    }

    #[test]
    fn every_drop_is_counted_but_logged_at_most_once_a_second_per_reason() {
        let drops = DropCounters::default();
        let t0 = 5_000;
        assert_eq!(drops.record(DropReason::UnknownFrame, t0), Some(1));
        for k in 1..=100 {
            assert_eq!(drops.record(DropReason::UnknownFrame, t0 + k), None);
        }
        // Another reason has its own second.
        assert_eq!(drops.record(DropReason::Oversized, t0 + 10), Some(1));
        assert_eq!(drops.record(DropReason::UnknownFrame, t0 + 999), None);
        assert_eq!(drops.record(DropReason::UnknownFrame, t0 + 1000), Some(103));
        assert_eq!(drops.get(DropReason::UnknownFrame), 103);
        assert_eq!(drops.snapshot().oversized, 1);
    }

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
