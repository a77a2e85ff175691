//! The loop's clock: sleeping to absolute CLOCK_MONOTONIC deadlines (`clock_nanosleep` with
//! `TIMER_ABSTIME`, so lateness never accumulates), optionally waking early and spinning the
//! rest, and the thread's timer slack (its SCHED_FIFO, memory lock and CPU are
//! `skillspring_service::rt`'s, shared with the reproducer's loop).

use std::time::Duration;

use skillspring_proto::shm::monotonic_ns;

/// Sleeps until `deadline_ns` (CLOCK_MONOTONIC); with `spin` > 0 it sleeps until `spin` before
/// the deadline and busy-waits the rest. Returns the time it woke (ns).
pub fn wait_until(deadline_ns: u64, spin: Duration) -> u64 {
    let spin_ns = spin.as_nanos() as u64;
    if spin_ns == 0 {
        sleep_until(deadline_ns);
        return monotonic_ns();
    }
    sleep_until(deadline_ns.saturating_sub(spin_ns));
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return now;
        }
        std::hint::spin_loop();
    }
}

/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, resumed after signals.
fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // An absolute deadline is simply slept to again after a signal; any other error (EINVAL
        // cannot happen with a normalised timespec) returns, and the caller measures lateness.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Lowers the calling thread's timer slack to 1 ns: the default 50 us of slack would be added to
/// every wake-up of a thread on the normal scheduler (SCHED_FIFO threads have none). False if
/// the kernel refused.
pub fn lower_timer_slack() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long and affects the calling thread only.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_wakes_at_or_after_the_deadline() {
        for spin in [Duration::ZERO, Duration::from_micros(200)] {
            let deadline = monotonic_ns() + 2_000_000;
            let woke = wait_until(deadline, spin);
            assert!(woke >= deadline);
        }
        // A deadline in the past returns at once.
        let now = monotonic_ns();
        assert!(wait_until(now.saturating_sub(1_000_000), Duration::ZERO) >= now);
    }
}
