//! Where the effectors are, handed from the loop to the pose publisher (`pose_publisher.rs`):
//! [`PoseSnapshot`], the newest period's poses and measurement time, written by the loop
//! alone through a [`SeqLock`]. The loop's write is a dozen atomic stores: no lock, no
//! allocation, never waits. The reader never blocks the writer either: a read that overlaps a
//! write is retried a few times, then given up for this sample (the next one is a few
//! milliseconds away).

use skillspring_proto::quat::rotation_matrix;
use skillspring_proto::seqlock::SeqLock;
use skillspring_proto::shm::MAX_EFFECTORS;
use skillspring_proto::wire::FramePose;

/// One period's measurement, as the loop published it on iceoryx2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// The published state's sequence number (a newer measurement has a greater one).
    pub state_seq: u64,
    /// The state's `timestamp_ns`: CLOCK_MONOTONIC time of the measurement (ns).
    pub measured_ns: u64,
    /// Positions (m), world frame; effectors beyond the robot's count are zero.
    pub positions: [[f64; 3]; MAX_EFFECTORS],
    /// The wrists' orientations `[x, y, z, w]`; zero beyond the robot's count.
    pub orientations: [[f64; 4]; MAX_EFFECTORS],
}

/// Words of a [`Measurement`]: its sequence, its time, per effector three coordinates and
/// four of the quaternion.
const WORDS: usize = 2 + 7 * MAX_EFFECTORS;
const ORIENTATIONS: usize = 2 + 3 * MAX_EFFECTORS;

/// The newest [`Measurement`]: one writer (the loop), any number of readers.
#[derive(Default)]
pub struct PoseSnapshot(SeqLock<WORDS>);

impl PoseSnapshot {
    /// How many times a read that overlapped a write is tried again.
    const READ_ATTEMPTS: usize = 8;

    /// Stores `m` (the loop's side, once a period: atomic stores only). One writer at a time.
    pub fn write(&self, m: &Measurement) {
        let mut w = [0u64; WORDS];
        w[0] = m.state_seq;
        w[1] = m.measured_ns;
        let numbers = m
            .positions
            .iter()
            .flatten()
            .chain(m.orientations.iter().flatten());
        for (out, x) in w[2..].iter_mut().zip(numbers) {
            *out = x.to_bits();
        }
        self.0.write(&w);
    }

    /// The newest measurement, or `None` if none was written yet or every attempt overlapped a
    /// write (the writer is mid-store: the reader was preempted inside its copy).
    pub fn read(&self) -> Option<Measurement> {
        let mut w = [0u64; WORDS];
        self.0.read_if_newer(0, Self::READ_ATTEMPTS, &mut w)?;
        let mut m = Measurement {
            state_seq: w[0],
            measured_ns: w[1],
            positions: [[0.0; 3]; MAX_EFFECTORS],
            orientations: [[0.0; 4]; MAX_EFFECTORS],
        };
        for (x, bits) in m.positions.iter_mut().flatten().zip(&w[2..ORIENTATIONS]) {
            *x = f64::from_bits(*bits);
        }
        for (q, bits) in m.orientations.iter_mut().flatten().zip(&w[ORIENTATIONS..]) {
            *q = f64::from_bits(*bits);
        }
        Some(m)
    }
}

/// An effector's pose as a frame (D = 3): `A` its wrist's rotation, `b` its position, stamped
/// with the UNIX time `captured_ns` of its measurement.
pub fn frame_pose(position: [f64; 3], orientation: [f64; 4], captured_ns: u64) -> FramePose {
    FramePose {
        a: rotation_matrix(orientation).to_vec(),
        b: position.to_vec(),
        captured_ns,
    }
}

/// A CLOCK_MONOTONIC time `measured_ns` as UNIX time, given one reading of both clocks
/// (`now_unix_ns`, `now_monotonic_ns`) taken after it: now on the system clock minus the
/// measurement's age (a measurement "from the future" is taken as now).
pub fn unix_time_of(measured_ns: u64, now_unix_ns: u64, now_monotonic_ns: u64) -> u64 {
    now_unix_ns.saturating_sub(now_monotonic_ns.saturating_sub(measured_ns))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measurement(i: u64) -> Measurement {
        let x = i as f64;
        Measurement {
            state_seq: i,
            measured_ns: 1_000_000 * i,
            positions: [[x, -x, 0.5 * x], [x + 1.0, x + 2.0, x + 3.0]],
            orientations: [[0.0, 0.0, x.sin(), x.cos()], [x, 0.5, -x, 1.0]],
        }
    }

    #[test]
    fn a_snapshot_is_empty_until_written_then_holds_the_newest() {
        let snapshot = PoseSnapshot::default();
        assert_eq!(snapshot.read(), None);
        snapshot.write(&measurement(1));
        snapshot.write(&measurement(2));
        assert_eq!(snapshot.read(), Some(measurement(2)));
        assert_eq!(snapshot.read(), Some(measurement(2)));
    }

    #[test]
    fn a_reader_never_sees_half_a_write() {
        // Every word of measurement(i) is a function of i: a torn read would mix two of them.
        let snapshot = PoseSnapshot::default();
        std::thread::scope(|scope| {
            let writer =
                scope.spawn(|| (1..=200_000).for_each(|i| snapshot.write(&measurement(i))));
            let (mut reads, mut newest) = (0u64, 0);
            while !writer.is_finished() || reads == 0 {
                if let Some(m) = snapshot.read() {
                    assert_eq!(m, measurement(m.state_seq));
                    assert!(m.state_seq >= newest, "went back from {newest} to {m:?}");
                    newest = m.state_seq;
                    reads += 1;
                }
            }
        });
        assert_eq!(snapshot.read(), Some(measurement(200_000)));
    }

    #[test]
    fn a_pose_is_the_wrists_rotation_at_the_position_stamped_with_unix_time() {
        let pose = frame_pose([0.1, -0.2, 0.3], [0.0, 0.0, 0.0, 1.0], 42);
        assert_eq!(pose.a, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        // A half turn about z: x -> -x, y -> -y.
        let turned = frame_pose([0.0; 3], [0.0, 0.0, 1.0, 0.0], 42);
        let expected = [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(
            turned
                .a
                .iter()
                .zip(expected)
                .all(|(a, b)| (a - b).abs() < 1e-12),
            "{turned:?}"
        );
        assert_eq!(pose.b, [0.1, -0.2, 0.3]);
        assert_eq!(pose.captured_ns, 42);
        // Measured 2 ms before the clocks were read.
        assert_eq!(
            unix_time_of(8_000_000, 1_700_000_000_000_000_000, 10_000_000),
            1_699_999_999_998_000_000
        );
        assert_eq!(unix_time_of(12, 500, 10), 500);
    }
}
