//! Every byte from the network is hostile: each zenoh callback of a service runs its body
//! through here. A payload's size is checked against its key's [`Limit`] before it is decoded
//! ([`DropCounters::check_payload`]); a panic in a handler becomes an `Internal` error reply
//! (a query, [`DropCounters::answer`]) or a counted drop (a publication,
//! [`DropCounters::receive`]) instead of unwinding into zenoh's receive thread; every drop is
//! counted by reason and logged at most once a second per reason, so that a flood cannot
//! flood the log too (the panic hook stays quiet for the panics caught here:
//! [`quiet_caught_panics`]).
//!
//! The mechanics live here once; a service declares only its own reasons, with
//! [`drop_reasons!`](crate::drop_reasons), and its own limits.

use std::cell::{Cell, RefCell};
use std::fmt::Display;
use std::marker::PhantomData;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};

use skillspring_proto::clock::monotonic_ns;
use skillspring_proto::link::{error_reply, panic_message};
use skillspring_proto::wire::{ErrorCode, ErrorReply};
use zenoh::bytes::ZBytes;

/// For [`drop_reasons!`](crate::drop_reasons): its counts log through the service crate's
/// tracing, whatever the caller names it.
#[doc(hidden)]
pub use tracing as __tracing;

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

/// A service's reasons to drop an input, declared with [`drop_reasons!`](crate::drop_reasons).
pub trait Reason: Copy + 'static {
    /// How many reasons there are: every `index` is below it.
    const COUNT: usize;
    /// Over its key's [`Limit`] ([`DropCounters::check_payload`] counts it).
    const OVERSIZED: Self;
    /// Its handler panicked ([`DropCounters::answer`] and [`DropCounters::receive`] count it).
    const PANIC: Self;
    /// What the service's log calls a drop: "dropped", "refused".
    const VERB: &'static str;
    /// The counters at one moment, a field per reason.
    type Counts;

    fn index(self) -> usize;
    /// As the log names it.
    fn name(self) -> &'static str;
    /// The counts, each reason's from `get`.
    fn counts(get: impl Fn(Self) -> u64) -> Self::Counts;
}

/// Declares a service's drop reasons from one table: the reason enum (which must have
/// `Oversized` and `Panic`, counted by the guard itself), its [`Reason`] implementation, and
/// the struct of counts with a field per reason and its `log` (one info line, a field each).
///
/// ```text
/// skillspring_service::drop_reasons! {
///     /// Why a query was refused.
///     pub enum DropReason, counted in DropCounts, logged as "refused" {
///         /// Over its limit.
///         Oversized => oversized: "oversized",
///         /// Its handler panicked.
///         Panic => panics: "panic",
///     }
/// }
/// ```
#[macro_export]
macro_rules! drop_reasons {
    (
        $(#[$meta:meta])*
        $vis:vis enum $reason:ident, counted in $counts:ident, logged as $verb:literal {
            $( $(#[$variant_meta:meta])* $variant:ident => $field:ident : $name:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        $vis enum $reason {
            $( $(#[$variant_meta])* $variant, )+
        }

        impl $crate::guard::Reason for $reason {
            const COUNT: usize = [$(stringify!($variant)),+].len();
            const OVERSIZED: Self = Self::Oversized;
            const PANIC: Self = Self::Panic;
            const VERB: &'static str = $verb;
            type Counts = $counts;

            fn index(self) -> usize {
                self as usize
            }

            fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => $name, )+
                }
            }

            fn counts(get: impl Fn(Self) -> u64) -> $counts {
                $counts {
                    $( $field: get(Self::$variant), )+
                }
            }
        }

        /// The drop counters at one moment.
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        $vis struct $counts {
            $( pub $field: u64, )+
        }

        impl $counts {
            /// One info line with every counter.
            pub fn log(&self, message: &str) {
                $crate::guard::__tracing::info!($( $field = self.$field, )+ "{message}");
            }
        }
    };
}

/// Inputs dropped, by reason, shared by every callback; with the time each reason may be
/// logged again.
#[derive(Debug)]
pub struct DropCounters<R> {
    counts: Box<[AtomicU64]>,
    /// Milliseconds (monotonic clock) before which this reason is not logged again.
    quiet_until_ms: Box<[AtomicU64]>,
    reasons: PhantomData<R>,
}

impl<R: Reason> Default for DropCounters<R> {
    fn default() -> Self {
        let zeros = || (0..R::COUNT).map(|_| AtomicU64::new(0)).collect();
        DropCounters {
            counts: zeros(),
            quiet_until_ms: zeros(),
            reasons: PhantomData,
        }
    }
}

/// At most one log line per reason in this many milliseconds.
const LOG_EVERY_MS: u64 = 1000;

impl<R: Reason> DropCounters<R> {
    /// Counts a dropped input and logs why (warn), unless this reason was logged less than a
    /// second ago.
    pub fn count(&self, reason: R, key: &str, why: impl Display) {
        if let Some(total) = self.record(reason, monotonic_ns() / 1_000_000) {
            tracing::warn!(
                %key,
                total,
                "{} ({}): {why} (one such line a second at most)",
                R::VERB,
                reason.name()
            );
        }
    }

    /// Counts one drop at `now_ms`; the total so far if this one is to be logged.
    fn record(&self, reason: R, now_ms: u64) -> Option<u64> {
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

    pub fn get(&self, reason: R) -> u64 {
        self.counts[reason.index()].load(Ordering::Relaxed)
    }

    pub fn snapshot(&self) -> R::Counts {
        R::counts(|reason| self.get(reason))
    }

    /// Checks the payload that arrived on `key` against its limit, before anything decodes
    /// it; one over it is counted as oversized.
    pub fn check_payload(
        &self,
        key: &str,
        limit: &Limit,
        payload: Option<&ZBytes>,
    ) -> Result<(), Oversized> {
        limit
            .check_payload(payload)
            .inspect_err(|e| self.count(R::OVERSIZED, key, e))
    }

    /// Runs a subscriber's handler for a publication on `key`: a panic drops the publication
    /// (counted, logged) and the subscriber keeps receiving.
    pub fn receive(&self, key: &str, handler: impl FnOnce()) {
        if let Err(panicked) = caught(handler) {
            let message = format!("internal error handling {key}: {}", panicked.message);
            self.count(R::PANIC, key, panicked.located(&message));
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
            self.count(R::PANIC, key, panicked.located(&message));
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
/// that make a handler panic cannot flood stderr. Every other panic (a loop thread's, a
/// task's, a monitor's) still goes to the previous hook. Called once, at start.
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

#[cfg(test)]
mod tests {
    use super::*;

    crate::drop_reasons! {
        /// A service's reasons, for these tests.
        enum TestReason, counted in TestCounts, logged as "dropped" {
            Oversized => oversized: "oversized",
            Undecodable => undecodable: "undecodable",
            UnknownFrame => unknown_frames: "unknown frame",
            Panic => panics: "panic",
        }
    }

    type Drops = DropCounters<TestReason>;

    #[test]
    fn a_panicking_query_handler_yields_an_internal_error_reply() {
        let drops = Drops::default();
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
        assert_eq!(drops.get(TestReason::Panic), 1);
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
        assert_eq!(drops.get(TestReason::Panic), 2);
        // A handler that returns is passed through, and counts nothing.
        assert_eq!(drops.answer("k", || Ok::<_, ErrorReply>(7)), Ok(7));
        let refused = error_reply(ErrorCode::BadRequest, "no");
        assert_eq!(
            drops.answer("k", || Err::<(), _>(refused.clone())),
            Err(refused)
        );
        assert_eq!(drops.get(TestReason::Panic), 2);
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
            TestCounts {
                panics: 3,
                ..Default::default()
            }
        );
    }

    #[test]
    fn a_panicking_subscriber_handler_is_a_counted_drop() {
        let drops = Drops::default();
        let n = 42;
        drops.receive("skill/frames/reach/goal", || panic!("bad pose {n}"));
        drops.receive("skill/frames/reach/goal", || panic!("again"));
        let mut ran = false;
        drops.receive("skill/frames/reach/goal", || ran = true);
        assert!(ran);
        assert_eq!(
            drops.snapshot(),
            TestCounts {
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
        let drops = Drops::default();
        let state = std::sync::Mutex::new(1);
        drops.receive("k", || {
            let _held = state.lock().unwrap_or_else(|p| p.into_inner());
            panic!("while holding the lock");
        });
        assert_eq!(*state.lock().unwrap_or_else(|p| p.into_inner()), 1);
    }

    #[test]
    fn every_drop_is_counted_but_logged_at_most_once_a_second_per_reason() {
        let drops = Drops::default();
        let t0 = 5_000;
        assert_eq!(drops.record(TestReason::UnknownFrame, t0), Some(1));
        for k in 1..=100 {
            assert_eq!(drops.record(TestReason::UnknownFrame, t0 + k), None);
        }
        // Another reason has its own second.
        assert_eq!(drops.record(TestReason::Oversized, t0 + 10), Some(1));
        assert_eq!(drops.record(TestReason::UnknownFrame, t0 + 999), None);
        assert_eq!(drops.record(TestReason::UnknownFrame, t0 + 1000), Some(103));
        assert_eq!(drops.get(TestReason::UnknownFrame), 103);
        assert_eq!(drops.snapshot().oversized, 1);

        let drops = Drops::default();
        assert_eq!(drops.record(TestReason::Oversized, 10_000), Some(1));
        for k in 1..=50 {
            assert_eq!(drops.record(TestReason::Oversized, 10_000 + k), None);
        }
        assert_eq!(drops.record(TestReason::Undecodable, 10_020), Some(1));
        assert_eq!(drops.record(TestReason::Oversized, 11_000), Some(52));
        assert_eq!(drops.snapshot().oversized, 52);
    }

    #[test]
    fn payloads_over_their_limit_are_counted_and_never_decoded() {
        let limit = Limit {
            what: "a push",
            bytes: 4096,
            flag: None,
        };
        let drops = Drops::default();
        let payload = ZBytes::from(vec![0u8; 5000]);
        let e = drops
            .check_payload("k", &limit, Some(&payload))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "a push of 5000 bytes is over the limit of 4096 bytes"
        );
        assert!(drops.check_payload("k", &limit, None).is_ok());
        drops.snapshot().log("inputs dropped so far");
        assert_eq!(
            drops.snapshot(),
            TestCounts {
                oversized: 1,
                ..Default::default()
            }
        );
    }
}
