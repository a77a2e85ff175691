//! Start-up shared by the trainer, the reproducer, joint-sim and the `skill` CLI, in the style
//! of mini-redis's `server::run(listener, shutdown)`: a service parses its own flags with
//! [`ZenohArgs`] flattened in, calls [`init_logging`], and [`serve`] runs its body on the
//! [`runtime`] zenoh needs; the body ends at [`Shutdown::signalled`]. Hostile input from the
//! network goes through [`guard`]. A file the user named that cannot be read or parsed is a
//! [`file::FileError`]. A loop thread's real-time options (SCHED_FIFO, locked memory, a pinned
//! CPU) are [`rt`]'s. The tasks a service joins at shutdown (reply tasks, panics) are
//! [`tasks`]'.

pub mod file;
pub mod guard;
pub mod rt;
mod shutdown;
pub mod tasks;
mod zenoh_args;

pub use shutdown::Shutdown;
pub use zenoh_args::{parse_endpoint, Role, ZenohArgs};

/// Logs to stderr (coloured on a terminal), filtered by `RUST_LOG`, `info` by default.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// Runs a service: settings that were refused end it with exit code 2; otherwise `body` runs
/// on a runtime of `worker_threads`, and its error ends it with exit code 1 (logged, and
/// printed on stderr for whoever started it).
pub fn serve<S, E, T, R, F>(
    settings: Result<S, E>,
    worker_threads: usize,
    body: impl FnOnce(S) -> F,
) -> Result<T, std::process::ExitCode>
where
    E: std::fmt::Display,
    R: std::fmt::Display,
    F: std::future::Future<Output = Result<T, R>>,
{
    let settings = settings.map_err(|e| {
        eprintln!("error: {e}");
        std::process::ExitCode::from(2)
    })?;
    let fail = |e: &dyn std::fmt::Display| {
        tracing::error!("{e}");
        eprintln!("error: {e}");
        std::process::ExitCode::from(1)
    };
    let runtime = runtime(worker_threads)
        .map_err(|e| fail(&format_args!("cannot start the tokio runtime: {e}")))?;
    runtime.block_on(body(settings)).map_err(|e| fail(&e))
}

/// The runtime a zenoh program runs on: multi-threaded, since zenoh's `wait()` panics on a
/// current-thread one.
pub fn runtime(worker_threads: usize) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(worker_threads)
        .enable_all()
        .build()
}
