//! The real-time thread: wait for a state (iceoryx2 event, or spinning if configured), take
//! the newest, answer it (`answer`: one `Core::step`, or a hold when the step fails), send the
//! command, record the latency. Statistics live in preallocated histograms and the
//! status's counters (`core::Status`).

use std::sync::Arc;
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use skillspring_proto::shm::{
    acquire_command_entry, command_board, monotonic_ns, open_command_writer, remove_dead_nodes,
    state_service, Command, RobotState, ShmServices,
};
use skillspring_proto::wire::LoopStats;

// The tick answered, or a hold: re-exported where the loop uses it.
pub use crate::core::answer;
use crate::core::{Core, CoreConfig, Shared};

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error("iceoryx2: {0}")]
    Iceoryx(String),
}

fn iox<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> LoopError {
    move |e| LoopError::Iceoryx(format!("{what}: {e:?}"))
}

/// Settings of the real-time thread.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub robot: String,
    /// iceoryx2's global prefix (tests give each a distinct one).
    pub iox_prefix: Option<String>,
    /// Poll for states instead of sleeping on the event.
    pub spin: bool,
    /// The tick's settings; its `period_ns`, the joint side's period, is also the lateness
    /// threshold: a command later than this after its state counts as late.
    pub core: CoreConfig,
}

/// The iceoryx2 configuration with the prefix, if any.
pub fn iox_config(prefix: Option<&str>) -> Result<Config, LoopError> {
    let mut config = Config::default();
    if let Some(p) = prefix {
        config.global.prefix = FileName::new(p.as_bytes()).map_err(iox("prefix"))?;
    }
    Ok(config)
}

/// Percentiles of the histograms (microseconds), of the loop driving `effector`.
pub fn summarize(
    effector: usize,
    ticks: u64,
    late: u64,
    latency: &Histogram<u64>,
    compute: &Histogram<u64>,
) -> LoopStats {
    let us = |v: u64| v as f64 / 1000.0;
    LoopStats {
        ticks,
        late_ticks: late,
        latency_p50_us: us(latency.value_at_quantile(0.5)),
        latency_p99_us: us(latency.value_at_quantile(0.99)),
        latency_p999_us: us(latency.value_at_quantile(0.999)),
        latency_max_us: us(latency.max()),
        tick_p50_us: us(compute.value_at_quantile(0.5)),
        tick_p99_us: us(compute.value_at_quantile(0.99)),
        tick_max_us: us(compute.max()),
        effector: effector as u64,
    }
}

/// The loop's iceoryx2 ports: states in (and their event), commands out on this effector's
/// board. The services and the node live as long as the ports.
struct Ports {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    entry: iceoryx2::port::writer::EntryHandleMut<ipc::Service, u64, Command>,
    _writer: iceoryx2::port::writer::Writer<ipc::Service, u64>,
    _board: iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, u64>,
    _states: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        RobotState,
        (),
    >,
    _events: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl Ports {
    fn open(config: &LoopConfig) -> Result<Ports, LoopError> {
        let iox_cfg = iox_config(config.iox_prefix.as_deref())?;
        // Signals belong to the service (tokio), not to iceoryx2.
        let node = NodeBuilder::new()
            .config(&iox_cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("node"))?;
        let names = ShmServices::for_robot(&config.robot);
        let name = |s: &str| ServiceName::new(s).map_err(iox("service name"));
        // A joint side of another shared-memory layout is refused here, naming both.
        let states = state_service(&node, &config.robot).map_err(LoopError::Iceoryx)?;
        let events = node
            .service_builder(&name(&names.state_ready)?)
            .event()
            .open_or_create()
            .map_err(iox("event service"))?;
        let subscriber = states
            .subscriber_builder()
            .create()
            .map_err(iox("state subscriber"))?;
        // A killed earlier reproducer may still hold the blackboard's single writer port.
        remove_dead_nodes(&iox_cfg);
        // The board of the effector this skill drives: another arm has a reproducer of its own.
        let board = command_board(&node, &config.robot, config.core.effector)
            .map_err(LoopError::Iceoryx)?;
        let writer =
            open_command_writer(&board, Duration::from_secs(2)).map_err(LoopError::Iceoryx)?;
        let entry = acquire_command_entry(&board, &writer).map_err(LoopError::Iceoryx)?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(iox("state listener"))?;
        Ok(Ports {
            subscriber,
            listener,
            entry,
            _writer: writer,
            _board: board,
            _states: states,
            _events: events,
            _node: node,
        })
    }

    /// The newest state received since the last call, if any.
    fn newest(&self) -> Option<RobotState> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            newest = Some(*sample);
        }
        newest
    }
}

/// The loop's figures: latency (state to command sent) and compute histograms, preallocated
/// (1 ns .. 10 s, 3 significant digits: recording never allocates), and the counts.
struct Figures {
    latency: Histogram<u64>,
    compute: Histogram<u64>,
    ticks: u64,
    late: u64,
}

impl Figures {
    fn new() -> Figures {
        let latency =
            Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds");
        Figures {
            compute: latency.clone(),
            latency,
            ticks: 0,
            late: 0,
        }
    }

    /// One command, computed from `t0` to `t1`, for a state stamped `state_ns`; a latency over
    /// `period_ns` is late.
    fn record(&mut self, state_ns: u64, t0: u64, t1: u64, period_ns: u64) {
        let lat = t1.saturating_sub(state_ns);
        self.latency.saturating_record(lat.max(1));
        self.compute.saturating_record((t1 - t0).max(1));
        self.ticks += 1;
        if lat > period_ns {
            self.late += 1;
        }
    }

    fn summary(&self, effector: usize) -> LoopStats {
        summarize(
            effector,
            self.ticks,
            self.late,
            &self.latency,
            &self.compute,
        )
    }
}

/// Runs the loop until the service shuts down (`Inputs::shut_down`); `on_start` runs on the
/// loop thread once it is set up (tests use it to start counting allocations). `publish_stats`
/// is called about once a second from the loop with a copy of the statistics (it must not
/// block: a ring push).
pub fn run(
    shared: Arc<Shared>,
    config: LoopConfig,
    on_start: impl FnOnce(),
    mut publish_stats: impl FnMut(LoopStats),
) -> Result<LoopStats, LoopError> {
    let ports = Ports::open(&config)?;
    let mut figures = Figures::new();
    let (effector, period_ns) = (config.core.effector, config.core.period_ns);
    let mut core = Core::new(config.core);
    let mut command = Command::default();
    let mut last_seq = u64::MAX;
    on_start();
    while !shared.inputs.shutting_down() {
        if !config.spin {
            // Sleeps until the joint side notifies (or 20 ms pass, to see the shutdown).
            let _ = ports.listener.timed_wait(|_| {}, Duration::from_millis(20));
        }
        let Some(state) = ports.newest() else {
            if config.spin {
                std::hint::spin_loop();
            }
            continue;
        };
        if state.seq == last_seq {
            continue;
        }
        last_seq = state.seq;
        let t0 = monotonic_ns();
        answer(&mut core, &shared, &state, t0, &mut command);
        let t1 = monotonic_ns();
        command.sent_ns = t1;
        ports.entry.update_with_copy(command);
        figures.record(state.timestamp_ns, t0, t1, period_ns);
        if figures.ticks % 1000 == 0 {
            publish_stats(figures.summary(effector));
        }
    }
    Ok(figures.summary(effector))
}
