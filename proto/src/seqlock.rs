//! A sequence lock over atomics: the newest `N` words from one writer to any number of
//! readers, where neither side may wait on the other (a real-time loop is one of them). The
//! writer's side is a few atomic stores; a read that overlaps a write is retried a bounded
//! number of times, then given up (the caller has the previous value, or the next write soon).
//! The reproducer's frame pose slots and joint-sim's effector pose snapshot are made of it.

use std::sync::atomic::{fence, AtomicU64, Ordering};

/// The newest `N` words. The sequence is twice the writes completed, odd while one is in
/// progress, 0 before the first.
pub struct SeqLock<const N: usize> {
    seq: AtomicU64,
    words: [AtomicU64; N],
}

impl<const N: usize> Default for SeqLock<N> {
    fn default() -> Self {
        SeqLock {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

impl<const N: usize> SeqLock<N> {
    /// Stores `values`. One writer at a time: the caller makes sure of it.
    pub fn write(&self, values: &[u64; N]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s + 1, Ordering::Relaxed);
        // Release fence: a reader that sees any word below also sees the odd sequence.
        fence(Ordering::Release);
        for (w, v) in self.words.iter().zip(values) {
            w.store(*v, Ordering::Relaxed);
        }
        // Release: the words are visible before the even sequence that says they are whole.
        self.seq.store(s + 2, Ordering::Release);
    }

    /// The version of the words (even; 0 = never written).
    pub fn version(&self) -> u64 {
        self.seq.load(Ordering::Acquire)
    }

    /// Copies the words into `out` and returns their version if they were written and their
    /// version is not `seen`; `None` if not, or if each of `attempts` reads overlapped a write
    /// (`out` may then hold a torn copy: use it only on `Some`).
    pub fn read_if_newer(&self, seen: u64, attempts: usize, out: &mut [u64; N]) -> Option<u64> {
        for _ in 0..attempts {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 == seen || s1 == 0 {
                return None;
            }
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            for (o, w) in out.iter_mut().zip(&self.words) {
                *o = w.load(Ordering::Relaxed);
            }
            // Acquire fence: the words are read before the sequence is checked again.
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return Some(s1);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_until_written_then_the_newest_once_per_version() {
        let lock = SeqLock::<3>::default();
        let mut out = [0; 3];
        assert_eq!(lock.read_if_newer(0, 4, &mut out), None);
        lock.write(&[1, 2, 3]);
        lock.write(&[4, 5, 6]);
        let v = lock.read_if_newer(0, 4, &mut out).unwrap();
        assert_eq!((v, out), (4, [4, 5, 6]));
        assert_eq!(lock.version(), 4);
        assert_eq!(lock.read_if_newer(v, 4, &mut out), None);
    }

    #[test]
    fn a_reader_never_sees_half_a_write() {
        // Every word of write i is a function of i: a torn read would mix two writes.
        let lock = std::sync::Arc::new(SeqLock::<8>::default());
        let words = |i: u64| std::array::from_fn(|k| i * 8 + k as u64);
        let writer = {
            let lock = std::sync::Arc::clone(&lock);
            std::thread::spawn(move || {
                for i in 1..=200_000 {
                    lock.write(&words(i));
                }
            })
        };
        let (mut reads, mut newest, mut out) = (0u64, 0, [0; 8]);
        while !writer.is_finished() || reads == 0 {
            if lock.read_if_newer(0, 8, &mut out).is_some() {
                let i = out[0] / 8;
                assert_eq!(out, words(i));
                assert!(i >= newest, "went back from {newest} to {i}");
                newest = i;
                reads += 1;
            }
        }
        writer.join().unwrap();
        lock.read_if_newer(0, 8, &mut out).unwrap();
        assert_eq!(out, words(200_000));
    }
}
