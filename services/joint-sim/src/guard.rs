//! Every byte from the network is hostile: the push queryable runs its handler through here. A
//! payload's size is checked before it is parsed ([`check_size`]); a panic in the handler
//! becomes an `Internal` error reply instead of unwinding into zenoh's receive thread; every
//! refused query is counted by reason and logged at most once a second per reason, so that a
//! flood cannot flood the log too (the panic hook stays quiet for the panics caught here:
//! [`quiet_caught_panics`]).

use std::any::Any;
use std::cell::{Cell, RefCell};
use std::fmt::Display;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};

use skillspring_proto::shm::monotonic_ns;
use skillspring_proto::wire::{ErrorCode, ErrorReply};

/// Largest push query (bytes): a push is about 60 bytes of JSON.
pub const MAX_PUSH_BYTES: usize = 4096;

/// A payload over its limit (never parsed).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} of {size} bytes is over the limit of {limit} bytes")]
pub struct Oversized {
    pub what: &'static str,
    pub size: usize,
    pub limit: usize,
}

/// Checks a payload's size against its limit, before anything reads it.
pub fn check_size(what: &'static str, size: usize, limit: usize) -> Result<(), Oversized> {
    if size <= limit {
        Ok(())
    } else {
        Err(Oversized { what, size, limit })
    }
}

impl From<Oversized> for ErrorReply {
    fn from(e: Oversized) -> ErrorReply {
        ErrorReply {
            code: ErrorCode::TooLarge,
            message: e.to_string(),
        }
    }
}

/// Why a query was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// Over its limit.
    Oversized,
    /// Not a push (JSON, fields, numbers out of range).
    Undecodable,
    /// The loop's push queue was full.
    QueueFull,
    /// Its handler panicked.
    Panic,
}

impl DropReason {
    const COUNT: usize = 4;

    fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            DropReason::Oversized => "oversized",
            DropReason::Undecodable => "undecodable",
            DropReason::QueueFull => "queue full",
            DropReason::Panic => "panic",
        }
    }
}

/// The drop counters at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DropCounts {
    pub oversized: u64,
    pub undecodable: u64,
    pub queue_full: u64,
    pub panics: u64,
}

impl DropCounts {
    /// One info line with every counter.
    pub fn log(&self, message: &str) {
        tracing::info!(
            oversized = self.oversized,
            undecodable = self.undecodable,
            queue_full = self.queue_full,
            panics = self.panics,
            "{message}"
        );
    }
}

/// Queries refused, by reason; with the time each reason may be logged again.
#[derive(Debug, Default)]
pub struct DropCounters {
    counts: [AtomicU64; DropReason::COUNT],
    /// Milliseconds (monotonic clock) before which this reason is not logged again.
    quiet_until_ms: [AtomicU64; DropReason::COUNT],
}

/// At most one log line per reason in this many milliseconds.
const LOG_EVERY_MS: u64 = 1000;

impl DropCounters {
    /// Counts a refused query and logs why (warn), unless this reason was logged less than a
    /// second ago.
    pub fn count(&self, reason: DropReason, key: &str, why: impl Display) {
        if let Some(total) = self.record(reason, monotonic_ns() / 1_000_000) {
            tracing::warn!(
                %key,
                total,
                "refused ({}): {why} (one such line a second at most)",
                reason.name()
            );
        }
    }

    /// Counts one at `now_ms`; the total so far if this one is to be logged.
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
            queue_full: self.get(DropReason::QueueFull),
            panics: self.get(DropReason::Panic),
        }
    }

    /// Runs a query's handler for `key`: a panic becomes an `Internal` error reply (counted,
    /// logged), so the querier hears why and the queryable keeps answering.
    pub fn answer<T>(
        &self,
        key: &str,
        handler: impl FnOnce() -> Result<T, ErrorReply>,
    ) -> Result<T, ErrorReply> {
        // What a handler touches is shared through atomics and poison-tolerant mutexes
        // (`unwrap_or_else(|p| p.into_inner())`), consistent when a holder unwinds: hence
        // `AssertUnwindSafe`.
        let outer = GUARDED.with(|g| g.replace(true));
        let result = catch_unwind(AssertUnwindSafe(handler));
        GUARDED.with(|g| g.set(outer));
        result.unwrap_or_else(|payload| {
            let message = format!(
                "internal error handling {key}: {}",
                panic_message(payload.as_ref())
            );
            // The querier hears what went wrong; the log also says where.
            let location = PANIC_LOCATION.with(|p| p.borrow_mut().take());
            match location {
                Some(at) => self.count(DropReason::Panic, key, format_args!("{message} (at {at})")),
                None => self.count(DropReason::Panic, key, &message),
            }
            Err(ErrorReply {
                code: ErrorCode::Internal,
                message,
            })
        })
    }
}

thread_local! {
    /// Set while a guarded handler runs on this thread.
    static GUARDED: Cell<bool> = const { Cell::new(false) };
    /// Where the last caught panic on this thread happened (written by the hook).
    static PANIC_LOCATION: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Makes the panic hook quiet for the panics [`DropCounters::answer`] catches: it logs those
/// (at most once a second, with where they happened), so that a flood of queries that make
/// the handler panic cannot flood stderr. Every other panic (the loop's, the monitor's) still
/// goes to the previous hook. Called once, at start.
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
    fn a_panicking_handler_yields_an_internal_error_reply_and_is_counted() {
        let drops = DropCounters::default();
        let reply: Result<(), ErrorReply> = drops.answer("skill/joint/r/push", || {
            panic!("effector {} out of range", 9)
        });
        assert_eq!(
            reply,
            Err(ErrorReply {
                code: ErrorCode::Internal,
                message: "internal error handling skill/joint/r/push: effector 9 out of range"
                    .into(),
            })
        );
        assert_eq!(drops.get(DropReason::Panic), 1);
        assert_eq!(drops.answer("k", || Ok::<_, ErrorReply>(3)), Ok(3));
        // With the quiet hook, the same; the thread is unmarked afterwards.
        quiet_caught_panics();
        assert!(drops
            .answer("k", || -> Result<(), _> { panic!("again") })
            .is_err());
        assert!(!GUARDED.with(Cell::get));
        assert_eq!(
            PANIC_LOCATION.with(|p| p.borrow().clone()),
            None,
            "taken by answer"
        );
        assert_eq!(
            drops.snapshot(),
            DropCounts {
                panics: 2,
                ..Default::default()
            }
        );
    }

    #[test]
    fn every_refusal_is_counted_but_logged_at_most_once_a_second_per_reason() {
        let drops = DropCounters::default();
        assert_eq!(drops.record(DropReason::Oversized, 10_000), Some(1));
        for k in 1..=50 {
            assert_eq!(drops.record(DropReason::Oversized, 10_000 + k), None);
        }
        assert_eq!(drops.record(DropReason::Undecodable, 10_020), Some(1));
        assert_eq!(drops.record(DropReason::Oversized, 11_000), Some(52));
        assert_eq!(drops.snapshot().oversized, 52);
    }

    #[test]
    fn sizes_over_the_limit_are_refused_as_too_large_with_the_limit_named() {
        assert_eq!(check_size("a push", MAX_PUSH_BYTES, MAX_PUSH_BYTES), Ok(()));
        let reply = ErrorReply::from(check_size("a push", 5000, MAX_PUSH_BYTES).unwrap_err());
        assert_eq!(reply.code, ErrorCode::TooLarge);
        assert_eq!(
            reply.message,
            "a push of 5000 bytes is over the limit of 4096 bytes"
        );
    }
}
