//! The one clock of the robot side's timestamps, CLOCK_MONOTONIC in nanoseconds: the shared
//! memory's (`shm`), the reproducer's and joint-sim's logs and the services' watchdogs. Its own
//! module, without the `shm` feature, so that a service with no shared memory (the trainer,
//! the router, the CLI) reads it without linking iceoryx2.

/// CLOCK_MONOTONIC in nanoseconds.
pub fn monotonic_ns() -> u64 {
    // std's Instant is CLOCK_MONOTONIC on Linux but opaque; read the clock itself so that
    // another process (or a C controller) shares the same time base.
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { clock_gettime(CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

const CLOCK_MONOTONIC: i32 = 1;

extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}
