//! The real-time options of a loop thread (joint-sim's clock loop, the reproducer's command
//! loop): SCHED_FIFO, locked memory and a pinned CPU. [`RealTimeArgs`] are the flags, checked
//! once into a [`RealTime`] at start-up (a priority or a CPU that cannot exist is an error);
//! [`RealTime::apply_to_this_thread`] then fails soft, since a loop without real-time
//! privileges still runs, only with worse tails: each thing it did not get is an [`RtWarning`].

/// The flags; flattened into a service's own.
#[derive(clap::Args, Debug, Clone, Default, PartialEq)]
pub struct RealTimeArgs {
    /// Run the loop thread with SCHED_FIFO at this priority (1-99) and lock the process's
    /// memory (mlockall); 0 (default) leaves the scheduler alone. Needs CAP_SYS_NICE or an
    /// rtprio limit of at least N (ulimit -r, systemd's LimitRTPRIO=), and for the lock
    /// CAP_IPC_LOCK or a large enough memlock limit (ulimit -l, LimitMEMLOCK=infinity);
    /// without them each is only a warning.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub rt_priority: i32,
    /// Pin the loop thread to CPU N (sched_setaffinity), e.g. one kept free of other work with
    /// isolcpus; default: wherever the scheduler puts it. A CPU this host does not have is
    /// refused at start; one the process may not use (its cpuset) is only a warning.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
}

/// Real-time options that can be applied: a priority SCHED_FIFO has, a CPU this host has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RealTime {
    /// 0: the normal scheduler.
    priority: i32,
    cpu: Option<usize>,
    /// `mlockall`: a page fault in the loop costs far more than its period.
    lock_memory: bool,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtError {
    #[error("--rt-priority must be 0 (off) or 1..=99, got {0}")]
    Priority(i32),
    #[error("--cpu {cpu}: this host has CPUs 0..={} only", .cpus - 1)]
    NoSuchCpu { cpu: usize, cpus: usize },
}

/// What [`RealTime::apply_to_this_thread`] did not get; the loop runs on without it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtWarning {
    #[error("no SCHED_FIFO for the loop (needs CAP_SYS_NICE): running with the normal scheduler")]
    NoFifo { priority: i32, error: String },
    #[error("cannot lock memory (mlockall): page faults may delay the loop")]
    NoMemoryLock { error: String },
    #[error("cannot pin the loop thread to its CPU (sched_setaffinity): it may migrate")]
    NoAffinity { cpu: usize, error: String },
}

impl RtWarning {
    /// Logs the warning with its details as fields (the same words wherever a loop runs).
    pub fn log(&self) {
        match self {
            RtWarning::NoFifo { priority, error } => {
                tracing::warn!(priority, error = %error, "{self}")
            }
            RtWarning::NoMemoryLock { error } => tracing::warn!(error = %error, "{self}"),
            RtWarning::NoAffinity { cpu, error } => {
                tracing::warn!(cpu, error = %error, "{self}")
            }
        }
    }
}

impl RealTimeArgs {
    /// Checks the flags against this host's CPUs.
    pub fn check(&self) -> Result<RealTime, RtError> {
        self.check_for(configured_cpus())
    }

    /// Checks the flags for a host with `cpus` CPUs.
    fn check_for(&self, cpus: usize) -> Result<RealTime, RtError> {
        if !(0..=99).contains(&self.rt_priority) {
            return Err(RtError::Priority(self.rt_priority));
        }
        // CPU_SET indexes a fixed-size mask: a CPU beyond it cannot be named either.
        let cpus = cpus.clamp(1, libc::CPU_SETSIZE as usize);
        if let Some(cpu) = self.cpu.filter(|&cpu| cpu >= cpus) {
            return Err(RtError::NoSuchCpu { cpu, cpus });
        }
        Ok(RealTime {
            priority: self.rt_priority,
            cpu: self.cpu,
            lock_memory: self.rt_priority > 0,
        })
    }
}

impl RealTime {
    /// The SCHED_FIFO priority; 0 for the normal scheduler.
    pub fn priority(&self) -> i32 {
        self.priority
    }

    /// The CPU the loop thread is pinned to, if any.
    pub fn cpu(&self) -> Option<usize> {
        self.cpu
    }

    /// Applies the options to the calling thread (the CPU and the scheduler are per thread,
    /// the memory lock is the process's); with the defaults it does nothing. Call it at the
    /// loop thread's start, before the loop runs: the returned list allocates.
    pub fn apply_to_this_thread(&self) -> Vec<RtWarning> {
        let mut warnings = Vec::new();
        if let Some(cpu) = self.cpu {
            if let Err(error) = pin_to_cpu(cpu) {
                warnings.push(RtWarning::NoAffinity {
                    cpu,
                    error: error.to_string(),
                });
            }
        }
        if self.priority > 0 {
            let param = libc::sched_param {
                sched_priority: self.priority,
            };
            // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                warnings.push(RtWarning::NoFifo {
                    priority: self.priority,
                    error: std::io::Error::last_os_error().to_string(),
                });
            }
        }
        if self.lock_memory {
            // SAFETY: a plain system call with flags.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
                warnings.push(RtWarning::NoMemoryLock {
                    error: std::io::Error::last_os_error().to_string(),
                });
            }
        }
        warnings
    }
}

/// `sched_setaffinity` of the calling thread to `cpu` alone; `cpu` < CPU_SETSIZE (checked).
fn pin_to_cpu(cpu: usize) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is a plain bit mask, valid when zeroed; CPU_SET's index is below
    // CPU_SETSIZE (`check_for`), so it stays inside the mask.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: `set` is a valid mask of the size given; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The CPUs this host has (online or not: one brought online later is still a valid --cpu);
/// not the process's affinity mask, which leaves out CPUs isolated with isolcpus, exactly the
/// ones a loop is pinned to.
fn configured_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    if n > 0 {
        n as usize
    } else {
        std::thread::available_parallelism().map_or(1, usize::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        real_time: RealTimeArgs,
    }

    fn flags(argv: &[&str]) -> RealTimeArgs {
        let mut all = vec!["loop"];
        all.extend_from_slice(argv);
        Flags::try_parse_from(all).expect("flags parse").real_time
    }

    #[test]
    fn the_defaults_leave_the_thread_alone() {
        let rt = flags(&[]).check_for(4).unwrap();
        assert_eq!(rt, RealTime::default());
        assert_eq!((rt.priority(), rt.cpu()), (0, None));
        assert!(rt.apply_to_this_thread().is_empty());
        // SAFETY: plain queries of the calling thread.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }

    #[test]
    fn a_priority_locks_memory_and_a_cpu_is_kept() {
        let rt = flags(&["--rt-priority", "80", "--cpu", "3"])
            .check_for(4)
            .unwrap();
        assert_eq!(
            rt,
            RealTime {
                priority: 80,
                cpu: Some(3),
                lock_memory: true
            }
        );
    }

    #[test]
    fn a_priority_or_a_cpu_that_cannot_exist_is_refused() {
        for (argv, error) in [
            (&["--rt-priority", "100"][..], RtError::Priority(100)),
            (&["--rt-priority=-1"], RtError::Priority(-1)),
            (&["--cpu", "4"], RtError::NoSuchCpu { cpu: 4, cpus: 4 }),
        ] {
            assert_eq!(flags(argv).check_for(4), Err(error.clone()), "{argv:?}");
        }
        assert_eq!(
            RtError::NoSuchCpu { cpu: 4, cpus: 4 }.to_string(),
            "--cpu 4: this host has CPUs 0..=3 only"
        );
        // The real host: its last CPU is accepted, the next one is not.
        let cpus = configured_cpus();
        let last = (cpus - 1).to_string();
        assert!(flags(&["--cpu", &last]).check().is_ok());
        let beyond = cpus.to_string();
        assert!(flags(&["--cpu", &beyond]).check().is_err());
    }

    #[test]
    fn a_spawned_thread_gets_sched_fifo_and_its_cpu() {
        // No memory lock here: MCL_FUTURE would hold for the whole test process.
        let rt = RealTime {
            priority: 10,
            cpu: Some(0),
            lock_memory: false,
        };
        let (warnings, policy, priority, on_cpu0) = std::thread::spawn(move || {
            let warnings = rt.apply_to_this_thread();
            let mut param = libc::sched_param { sched_priority: 0 };
            // SAFETY: plain queries of the calling thread into valid out-parameters.
            let policy = unsafe { libc::sched_getscheduler(0) };
            unsafe { libc::sched_getparam(0, &mut param) };
            let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
            unsafe { libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set) };
            let on_cpu0 = unsafe { libc::CPU_COUNT(&set) == 1 && libc::CPU_ISSET(0, &set) };
            (warnings, policy, param.sched_priority, on_cpu0)
        })
        .join()
        .unwrap();
        for warning in &warnings {
            match warning {
                RtWarning::NoFifo { error, .. } => {
                    println!("SCHED_FIFO is not permitted here ({error}): not checked");
                    assert_eq!(policy, libc::SCHED_OTHER);
                }
                RtWarning::NoAffinity { error, .. } => {
                    println!("CPU 0 is not permitted here ({error}): not checked");
                }
                RtWarning::NoMemoryLock { .. } => unreachable!("no lock was asked for"),
            }
        }
        if !warnings
            .iter()
            .any(|w| matches!(w, RtWarning::NoFifo { .. }))
        {
            assert_eq!((policy, priority), (libc::SCHED_FIFO, 10));
        }
        if !warnings
            .iter()
            .any(|w| matches!(w, RtWarning::NoAffinity { .. }))
        {
            assert!(on_cpu0, "the thread is pinned to CPU 0 alone");
        }
    }
}
