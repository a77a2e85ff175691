//! Lock-free hand-over between the real-time loop and the threads around it: a single-slot
//! mailbox that moves boxed values (models) in and out without the loop ever allocating or
//! freeing, latest-value slots for frame poses, and a bounded single-producer ring for
//! telemetry. None of them blocks either side.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering};

use skillspring_proto::seqlock::SeqLock;

/// One boxed value in flight. `put` (any thread) replaces what is waiting and returns it;
/// `take` (the loop) moves it out. Allocation and freeing stay with the non-loop side: the
/// loop hands replaced values back through a second mailbox.
pub struct Mailbox<T> {
    slot: AtomicPtr<T>,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Mailbox {
            slot: AtomicPtr::new(std::ptr::null_mut()),
        }
    }
}

impl<T> Mailbox<T> {
    /// Puts a value; what was waiting (not taken yet) comes back.
    pub fn put(&self, value: Box<T>) -> Option<Box<T>> {
        let old = self.slot.swap(Box::into_raw(value), Ordering::AcqRel);
        // SAFETY: every non-null pointer in the slot came from Box::into_raw and is owned by
        // the slot alone; swapping it out transfers that ownership here.
        (!old.is_null()).then(|| unsafe { Box::from_raw(old) })
    }

    /// Takes the waiting value, if any. Does not allocate or free.
    pub fn take(&self) -> Option<Box<T>> {
        let p = self.slot.swap(std::ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: as in `put`.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }

    /// Puts a value only if the slot is empty (the loop's way to hand back without freeing).
    pub fn try_put(&self, value: Box<T>) -> Result<(), Box<T>> {
        let p = Box::into_raw(value);
        match self.slot.compare_exchange(
            std::ptr::null_mut(),
            p,
            Ordering::AcqRel,
            Ordering::Acquire,
        ) {
            Ok(_) => Ok(()),
            // SAFETY: `p` was not stored, so it is still ours.
            Err(_) => Err(unsafe { Box::from_raw(p) }),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.slot.load(Ordering::Acquire).is_null()
    }
}

impl<T> Drop for Mailbox<T> {
    fn drop(&mut self) {
        drop(self.take());
    }
}

// SAFETY: the mailbox only moves owned boxes between threads.
unsafe impl<T: Send> Send for Mailbox<T> {}
unsafe impl<T: Send> Sync for Mailbox<T> {}

/// Numbers in a pose slot: A (3 x 3, row-major), b (3), the capture time (ns, on this host's
/// monotonic clock) and the skill selection (`Inputs::generation`) it was written for.
pub const POSE_WORDS: usize = 14;

/// The latest pose of one frame, written by one thread, read by the loop: a [`SeqLock`], so
/// reading never waits; a read that overlaps a write is retried a few times, then reported as
/// unchanged.
#[derive(Default)]
pub struct PoseSlot(SeqLock<POSE_WORDS>);

impl PoseSlot {
    /// How many times the loop tries a read that overlapped a write.
    const READ_ATTEMPTS: usize = 4;

    /// Writes a pose (one writer at a time: the frame's zenoh subscriber).
    pub fn write(&self, values: &[f64; POSE_WORDS]) {
        self.0.write(&values.map(f64::to_bits));
    }

    /// The pose's version (even, 0 = never written).
    pub fn version(&self) -> u64 {
        self.0.version()
    }

    /// Copies the pose if it changed since `seen`; returns its version.
    pub fn read_if_newer(&self, seen: u64, out: &mut [f64; POSE_WORDS]) -> Option<u64> {
        let mut bits = [0; POSE_WORDS];
        let version = self.0.read_if_newer(seen, Self::READ_ATTEMPTS, &mut bits)?;
        *out = bits.map(f64::from_bits);
        Some(version)
    }
}

/// A bounded single-producer single-consumer ring of `Copy` records: the loop pushes (dropping
/// the record when full), a non-loop thread pops.
pub struct Ring<T: Copy, const N: usize> {
    head: AtomicUsize,
    tail: AtomicUsize,
    dropped: AtomicU64,
    cells: [UnsafeCell<T>; N],
}

// SAFETY: one producer and one consumer; a cell is written only between the producer's check
// and its publication of `head`, read only between the consumer's check and its `tail` store.
unsafe impl<T: Copy + Send, const N: usize> Sync for Ring<T, N> {}

impl<T: Copy, const N: usize> Ring<T, N> {
    pub fn new(fill: T) -> Self {
        Ring {
            head: AtomicUsize::new(0),
            tail: AtomicUsize::new(0),
            dropped: AtomicU64::new(0),
            cells: std::array::from_fn(|_| UnsafeCell::new(fill)),
        }
    }

    /// Pushes a record (producer only); `false` (and counted) when full.
    pub fn push(&self, value: T) -> bool {
        let head = self.head.load(Ordering::Relaxed);
        let tail = self.tail.load(Ordering::Acquire);
        if head.wrapping_sub(tail) >= N {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: the consumer does not read this cell until `head` moves past it.
        unsafe { *self.cells[head % N].get() = value };
        self.head.store(head.wrapping_add(1), Ordering::Release);
        true
    }

    /// Pops a record (consumer only).
    pub fn pop(&self) -> Option<T> {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Acquire);
        if tail == head {
            return None;
        }
        // SAFETY: the producer does not write this cell until `tail` moves past it.
        let value = unsafe { *self.cells[tail % N].get() };
        self.tail.store(tail.wrapping_add(1), Ordering::Release);
        Some(value)
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn mailbox_moves_values_and_hands_back_the_waiting_one() {
        let m = Mailbox::default();
        assert!(m.put(Box::new(1)).is_none());
        assert_eq!(m.put(Box::new(2)).map(|b| *b), Some(1));
        assert_eq!(m.take().map(|b| *b), Some(2));
        assert!(m.take().is_none());
        assert!(m.try_put(Box::new(3)).is_ok());
        assert_eq!(m.try_put(Box::new(4)).map_err(|b| *b), Err(4));
    }

    #[test]
    fn pose_slot_never_tears_under_concurrent_writes() {
        let slot = Arc::new(PoseSlot::default());
        let writer = {
            let slot = Arc::clone(&slot);
            std::thread::spawn(move || {
                for k in 1..=200_000u64 {
                    slot.write(&[k as f64; POSE_WORDS]);
                }
            })
        };
        let mut seen = 0;
        let mut out = [0.0; POSE_WORDS];
        let mut reads = 0;
        while !writer.is_finished() || reads == 0 {
            if let Some(v) = slot.read_if_newer(seen, &mut out) {
                assert!(out.iter().all(|&x| x == out[0]), "torn read: {out:?}");
                seen = v;
                reads += 1;
            }
        }
        writer.join().unwrap();
        assert!(reads > 0);
    }

    #[test]
    fn ring_is_fifo_bounded_and_counts_drops() {
        let r: Ring<u32, 4> = Ring::new(0);
        for k in 0..6 {
            r.push(k);
        }
        assert_eq!(r.dropped(), 2);
        assert_eq!(
            (0..5).map(|_| r.pop()).collect::<Vec<_>>(),
            vec![Some(0), Some(1), Some(2), Some(3), None]
        );
    }
}
