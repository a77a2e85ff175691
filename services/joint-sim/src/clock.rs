//! The loop's clock: sleeping to absolute CLOCK_MONOTONIC deadlines (`clock_nanosleep` with
//! `TIMER_ABSTIME`, so lateness never accumulates), optionally waking early and spinning the
//! rest, and the thread's real-time setup, each part failing soft.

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

/// What the real-time setup of the loop thread got; each item failed soft.
#[derive(Debug, Default)]
pub struct RealtimeSetup {
    /// The thread's timer slack is 1 ns instead of the default 50 us.
    pub timer_slack: bool,
    /// `SCHED_FIFO` at the requested priority.
    pub fifo: Option<Result<i32, String>>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub locked: Option<Result<(), String>>,
}

/// Prepares the calling thread for the loop: timer slack down to 1 ns (the default 50 us of slack
/// would be added to every wake-up of a normal thread); with `rt_priority` > 0 also SCHED_FIFO
/// and locked memory. Never fails: the caller logs what it did not get.
pub fn prepare_thread(rt_priority: i32) -> RealtimeSetup {
    let mut setup = RealtimeSetup {
        // SAFETY: PR_SET_TIMERSLACK takes an unsigned long and affects the calling thread only.
        timer_slack: unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } == 0,
        ..Default::default()
    };
    if rt_priority > 0 {
        let param = libc::sched_param {
            sched_priority: rt_priority,
        };
        // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        setup.fifo = Some(if rc == 0 {
            Ok(rt_priority)
        } else {
            Err(std::io::Error::last_os_error().to_string())
        });
        // SAFETY: plain system call with flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        setup.locked = Some(if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error().to_string())
        });
    }
    setup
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
