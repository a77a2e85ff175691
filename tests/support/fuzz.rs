//! The fuzzer, on stable Rust: the golden messages of `proto/golden` mutated (bit flips, length
//! fields set to huge values, bytes inserted, deleted, spliced between messages) and random
//! bytes. Two kinds of target use it:
//! - `decode`: every wire decoder in process. A payload must decode or be refused, never panic;
//!   one that decodes must re-encode to the same bytes (the decoder accepts only what the
//!   encoder writes); and the bytes it allocates on the way are bounded by the payload's size.
//! - the live targets (`tests/fuzz.rs`, `skillspring-fuzz`): every key of WIRE.md on running
//!   services, which must answer every query and stay up.
//!
//! Deterministic per seed, bounded in count and time.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use skillspring_model::rng::Rng;
use skillspring_proto::wire::*;

/// The golden messages, by name (the file stem: the message's type).
pub fn golden_seeds() -> Vec<(String, Vec<u8>)> {
    let dir = crate::golden_dir();
    let mut seeds: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| {
            let path = e.ok()?.path();
            let name = path.file_stem()?.to_str()?.to_string();
            (path.extension()? == "bin").then(|| (name, std::fs::read(&path).unwrap()))
        })
        .collect();
    seeds.sort();
    seeds
}

/// Lengths a hostile sender likes to claim.
const HUGE: [u64; 8] = [0, 1, 255, 1 << 20, 1 << 32, 1 << 44, u64::MAX / 8, u64::MAX];

/// Mutations of seed messages.
pub struct Mutator {
    rng: Rng,
    seeds: Vec<(String, Vec<u8>)>,
}

impl Mutator {
    pub fn new(seed: u64, seeds: Vec<(String, Vec<u8>)>) -> Self {
        Mutator {
            rng: Rng::seed(seed),
            seeds,
        }
    }

    pub fn below(&mut self, n: usize) -> usize {
        self.rng.below(n.max(1))
    }

    /// 1 in 16: random bytes; else 1 to 4 mutations stacked on `seed`.
    pub fn mutate(&mut self, seed: &[u8]) -> Vec<u8> {
        if self.below(16) == 0 {
            let len = self.below(257);
            return (0..len).map(|_| self.rng.next_u64() as u8).collect();
        }
        let mut b = seed.to_vec();
        for _ in 0..1 + self.below(4) {
            self.mutate_once(&mut b);
        }
        b
    }

    fn mutate_once(&mut self, b: &mut Vec<u8>) {
        let at = self.below(b.len() + 1);
        match self.below(8) {
            0 if !b.is_empty() => {
                let i = at.min(b.len() - 1);
                b[i] ^= 1 << self.below(8);
            }
            1 if !b.is_empty() => {
                let i = at.min(b.len() - 1);
                b[i] = [0u8, 1, 2, 0x7f, 0x80, 0xff][self.below(6)];
            }
            // A length (or any u64) set to a value a liar would claim.
            2 | 3 if b.len() >= 8 => {
                let i = at.min(b.len() - 8);
                let v = HUGE[self.below(HUGE.len())];
                b[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            4 => {
                let n = 1 + self.below(16);
                let bytes: Vec<u8> = (0..n).map(|_| self.rng.next_u64() as u8).collect();
                b.splice(at..at, bytes);
            }
            5 if !b.is_empty() => {
                let end = (at + 1 + self.below(16)).min(b.len());
                b.drain(at.min(end)..end);
            }
            6 => b.truncate(at),
            _ => {
                // Splice: the tail of another message.
                let which = self.rng.below(self.seeds.len());
                let from = self.rng.below(self.seeds[which].1.len() + 1);
                b.truncate(at);
                b.extend_from_slice(&self.seeds[which].1[from..]);
            }
        }
    }
}

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

/// A global allocator that tracks the live and peak bytes of the current thread, so that the
/// decode target can bound what one payload makes the decoder allocate. A binary that uses
/// [`decode_target`] installs it: `#[global_allocator] static A: PeakAlloc = PeakAlloc;`.
pub struct PeakAlloc;

fn grow(n: usize) {
    let _ = LIVE.try_with(|l| {
        let v = l.get().saturating_add(n);
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

fn shrink(n: usize) {
    let _ = LIVE.try_with(|l| l.set(l.get().saturating_sub(n)));
}

// SAFETY: every call is forwarded to the system allocator unchanged; only counters are added.
unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        // SAFETY: the caller's contract for this method, passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        shrink(layout.size());
        // SAFETY: the caller's contract for this method, passed on unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        // SAFETY: the caller's contract for this method, passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        shrink(layout.size());
        grow(new_size);
        // SAFETY: the caller's contract for this method, passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Runs `f` and returns what it gave with the peak bytes it had allocated at once.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let out = f();
    (out, PEAK.with(Cell::get).saturating_sub(base))
}

/// Bytes a decoder may allocate for a payload of `len` bytes: a small multiple of it (rows of
/// f64 become `Vec`s, serde preallocates what a checked length allows) plus a constant.
pub fn allocation_bound(len: usize) -> usize {
    64 * len + (64 << 10)
}

type Roundtrip = fn(&[u8]) -> Result<Vec<u8>, DecodeError>;

fn roundtrip<M: Message>(bytes: &[u8]) -> Result<Vec<u8>, DecodeError> {
    decode_bytes::<M>(bytes).map(|m| encode(&m))
}

/// Every message's decoder, by the name of its golden file.
pub fn decoders() -> Vec<(&'static str, Roundtrip)> {
    vec![
        ("CancelRequest", roundtrip::<CancelRequest>),
        ("DemoAdded", roundtrip::<DemoAdded>),
        ("DemoDeleted", roundtrip::<DemoDeleted>),
        ("DemoList", roundtrip::<DemoList>),
        ("DemoUpload", roundtrip::<DemoUpload>),
        ("ErrorReply", roundtrip::<ErrorReply>),
        ("FramePose", roundtrip::<FramePose>),
        ("JobList", roundtrip::<JobList>),
        ("JobStatus", roundtrip::<JobStatus>),
        ("LoopStats", roundtrip::<LoopStats>),
        ("ModelMessage", roundtrip::<ModelMessage>),
        ("ReproduceRequest", roundtrip::<ReproduceRequest>),
        ("ReproducerControl", roundtrip::<ReproducerControl>),
        ("ReproducerStatus", roundtrip::<ReproducerStatus>),
        ("ReproducerTelemetry", roundtrip::<ReproducerTelemetry>),
        ("Reproduction", roundtrip::<Reproduction>),
        ("TrainAccepted", roundtrip::<TrainAccepted>),
        ("TrainRequest", roundtrip::<TrainRequest>),
    ]
}

/// What a fuzz run did.
#[derive(Debug, Default, Clone)]
pub struct Tally {
    pub tried: u64,
    /// Outcome -> count (for the decoders: "decoded" or "refused"; live: the reply codes).
    pub outcomes: BTreeMap<String, u64>,
    /// Payloads that broke a rule, with the rule; empty when all is well.
    pub failures: Vec<String>,
    pub peak_ratio: f64,
}

impl Tally {
    pub fn count(&mut self, outcome: impl Into<String>) {
        *self.outcomes.entry(outcome.into()).or_default() += 1;
    }

    pub fn summary(&self) -> String {
        let outcomes: Vec<String> = self
            .outcomes
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        format!("{} payloads: {}", self.tried, outcomes.join(", "))
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Feeds every decoder mutated golden messages for `duration` (at most `max_runs` payloads);
/// `only` picks one decoder by name. Needs [`PeakAlloc`] installed.
pub fn decode_target(seed: u64, duration: Duration, max_runs: u64, only: Option<&str>) -> Tally {
    let seeds = golden_seeds();
    let decoders: Vec<_> = decoders()
        .into_iter()
        .filter(|(name, _)| only.is_none_or(|o| o == *name))
        .collect();
    assert!(!decoders.is_empty(), "no decoder named {only:?}");
    let (_, probe) = peak_of(|| std::hint::black_box(vec![0u8; 4096]));
    assert!(
        probe >= 4096,
        "the PeakAlloc allocator is not installed in this binary"
    );
    let mut m = Mutator::new(seed, seeds.clone());
    let mut tally = Tally::default();
    let start = Instant::now();
    while tally.tried < max_runs && start.elapsed() < duration {
        let (name, decode) = decoders[tally.tried as usize % decoders.len()];
        let golden = &seeds
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no golden file {name}.bin"))
            .1;
        let input = m.mutate(golden);
        tally.tried += 1;
        let (result, peak) = peak_of(|| std::panic::catch_unwind(|| decode(&input)));
        let bound = allocation_bound(input.len());
        tally.peak_ratio = tally.peak_ratio.max(peak as f64 / bound as f64);
        match result {
            Err(_) => tally
                .failures
                .push(format!("{name}: panicked on {}", hex(&input))),
            Ok(Ok(again)) => {
                tally.count("decoded");
                if again != input {
                    tally.failures.push(format!(
                        "{name}: decoded but re-encodes differently: {}",
                        hex(&input)
                    ));
                }
            }
            Ok(Err(_)) => tally.count("refused"),
        }
        if peak > bound {
            tally.failures.push(format!(
                "{name}: allocated {peak} bytes for a payload of {} (bound {bound}): {}",
                input.len(),
                hex(&input)
            ));
        }
        if tally.failures.len() >= 10 {
            break;
        }
    }
    tally
}
