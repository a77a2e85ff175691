//! `skillspring-trainer`: the service robot users and tools talk to over zenoh. It takes
//! demonstrations (stored durably before they are acknowledged), trains models on a worker pool
//! and publishes them to reproducers. Layout: `config` (file + flags, validated once) ->
//! [`run`]: session -> `handlers` (queries) -> `store` (disk) and `jobs` (EM workers). The
//! binary only parses flags, starts logging and calls [`run`].

pub mod config;
pub mod handlers;
pub mod job_store;
pub mod jobs;
pub mod store;
#[cfg(test)]
mod testing;

use std::sync::Arc;
use std::time::Duration;

use skillspring_proto::keys::{BadName, Keys};
use skillspring_proto::link::{encoding, panic_message, payload, LinkError};
use skillspring_proto::wire::{JobStatus, ModelMessage};
use skillspring_service::Shutdown;
use tokio::sync::mpsc::UnboundedReceiver;
use tokio::task::JoinHandle;

pub use crate::config::{Args, Config, ConfigError};
use crate::handlers::Context;
use crate::jobs::{Jobs, Outgoing};
use crate::store::{SharedStore, Store, StoreError};

/// Why the trainer stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// `--prefix` is not a valid key chunk.
    #[error("{0}")]
    Prefix(#[from] BadName),
    /// The data directory could not be opened, locked or loaded.
    #[error("data directory: {0}")]
    Store(#[from] StoreError),
    /// The zenoh session could not be opened, declared on or closed.
    #[error("{0}")]
    Link(#[from] LinkError),
    /// A task or worker thread of the trainer panicked (the others were still stopped).
    #[error("internal error: the trainer's {task} panicked: {message}")]
    Panicked { task: &'static str, message: String },
}

/// What a run that stopped cleanly held and did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Report {
    /// Skills, demos and models found in the data directory at start.
    pub skills: usize,
    pub demos: usize,
    pub models: usize,
    /// Every publication left before the session closed (else it was given up after 2 s).
    pub flushed: bool,
}

/// How long the last publications (job statuses, models) may take at shutdown.
const FLUSH_FOR: Duration = Duration::from_secs(2);

/// Serves `config` until `shutdown` fires, then stops everything it started: the queryables,
/// the workers (queued and running jobs fail, recorded), the background tasks (joined), the
/// publisher (flushed for up to 2 s) and the session.
pub async fn run(config: Config, mut shutdown: Shutdown) -> Result<Report, RunError> {
    let keys = Keys::new(&config.prefix)?;
    let (store, mut report) = open_store(&config)?;
    let store = Arc::new(SharedStore::new(store));
    let session = config.endpoints.open().await?;
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let jobs = Jobs::new(Arc::clone(&store), tx);
    let workers = jobs.spawn_workers(config.max_concurrent_trainings);
    let ctx = Arc::new(Context {
        keys: keys.clone(),
        store: Arc::clone(&store),
        jobs: Arc::clone(&jobs),
        limits: config.limits,
        trash_seconds: config.trash_seconds,
        in_flight: Arc::new(tokio::sync::Semaphore::new(
            config.limits.max_queries_in_flight,
        )),
    });
    let served = serve(&session, &ctx).await;
    let publisher = tokio::spawn(publish(session.clone(), keys.clone(), rx));
    let background = [
        (
            "republisher",
            tokio::spawn(republish_restarted(Arc::clone(&jobs))),
        ),
        (
            "purger",
            tokio::spawn(purge_periodically(store, config.trash_seconds)),
        ),
    ];
    let mut failures = Failures::default();
    match served {
        Ok(served) => {
            tracing::info!(prefix = %keys.prefix(), listen = ?config.endpoints.listen, connect = ?config.endpoints.connect, zid = %session.zid(), "trainer ready");
            shutdown.signalled().await;
            tracing::info!("shutting down");
            served.undeclare().await;
        }
        Err(e) => failures.first_error = Some(e),
    }
    for (task, handle) in background {
        handle.abort();
        failures.check(task, handle.await);
    }
    jobs.stop();
    for w in workers {
        match tokio::task::spawn_blocking(move || w.join()).await {
            Ok(Ok(())) => {}
            Ok(Err(p)) => failures.note("training worker", panic_message(p.as_ref())),
            Err(e) => failures.check("training worker", Err(e)),
        }
    }
    drop(ctx);
    drop(jobs);
    // The last statuses are flushed; the publisher ends when the workers' sender is gone.
    report.flushed = finish_publishing(publisher, &mut failures).await;
    let closed = session.close().await.map_err(LinkError::from);
    if let Some(e) = failures.first_error {
        return Err(e);
    }
    closed?;
    tracing::info!("stopped");
    Ok(report)
}

/// Opens and loads the data directory, logging what loading found, and purges the trash.
fn open_store(config: &Config) -> Result<(Store, Report), RunError> {
    let (mut store, anomalies) = Store::open(&config.data_dir)?;
    // Each anomaly says what loading found and what it did about it.
    for a in &anomalies {
        tracing::warn!("{a}");
    }
    // A purge that fails (a file it cannot remove) is tried again every minute.
    if let Err(e) = purge_trash(&mut store, config.trash_seconds) {
        tracing::warn!("cannot purge the trash (tried again in {PURGE_EVERY:?}): {e}");
    }
    let report = Report {
        skills: store.skills.len(),
        demos: store.skills.values().map(|s| s.demos.len()).sum(),
        models: store.skills.values().map(|s| s.model_versions.len()).sum(),
        flushed: false,
    };
    tracing::info!(data_dir = %config.data_dir.display(), skills = report.skills, demos = report.demos, models = report.models, "data loaded");
    Ok((store, report))
}

/// What is declared on the session while the trainer serves.
struct Served {
    queryables: Vec<zenoh::query::Queryable<()>>,
    token: zenoh::liveliness::LivelinessToken,
}

impl Served {
    /// Stops answering: a failure to undeclare is harmless, the session closes next.
    async fn undeclare(self) {
        for q in self.queryables {
            let _ = q.undeclare().await;
        }
        let _ = self.token.undeclare().await;
    }
}

/// Declares the queryables and the liveliness token.
async fn serve(session: &zenoh::Session, ctx: &Arc<Context>) -> Result<Served, RunError> {
    let keys = &ctx.keys;
    let handle = tokio::runtime::Handle::current();
    let mut queryables = Vec::new();
    for key in [
        keys.demos_all(),
        keys.train_all(),
        keys.models_all(),
        keys.reproduce_all(),
    ] {
        let (ctx, handle) = (Arc::clone(ctx), handle.clone());
        // The callback hands the query to a task, or refuses it at once when too many are in
        // flight: zenoh's receive thread never waits on a handler.
        let q = session
            .declare_queryable(&key)
            .callback(move |query| handlers::admit(&ctx, &handle, query))
            .await
            .map_err(LinkError::from)?;
        queryables.push(q);
    }
    let instance = session.zid().to_string();
    let token = session
        .liveliness()
        .declare_token(keys.alive("trainer", &instance))
        .await
        .map_err(LinkError::from)?;
    Ok(Served { queryables, token })
}

/// The first error of the shutdown (a panicked task, or a failed start); later ones logged.
#[derive(Default)]
struct Failures {
    first_error: Option<RunError>,
}

impl Failures {
    fn note(&mut self, task: &'static str, message: String) {
        tracing::error!(task, "panicked: {message}");
        self.first_error
            .get_or_insert(RunError::Panicked { task, message });
    }

    /// A joined task's end: cancelled (aborted at shutdown) is its normal end.
    fn check(&mut self, task: &'static str, joined: Result<(), tokio::task::JoinError>) {
        if let Err(e) = joined {
            if e.is_panic() {
                self.note(task, panic_message(e.into_panic().as_ref()));
            }
        }
    }
}

/// Waits up to [`FLUSH_FOR`] for the publisher to send what is left; `false` if it gave up.
async fn finish_publishing(mut publisher: JoinHandle<()>, failures: &mut Failures) -> bool {
    match tokio::time::timeout(FLUSH_FOR, &mut publisher).await {
        Ok(joined) => {
            failures.check("publisher", joined);
            true
        }
        Err(_) => {
            tracing::warn!("gave up flushing publications");
            publisher.abort();
            failures.check("publisher", publisher.await);
            false
        }
    }
}

/// Removes the deleted demos whose trash time has passed, logging each.
fn purge_trash(store: &mut Store, trash_seconds: u64) -> Result<(), StoreError> {
    for (skill, id) in store.purge_trash(store::unix_now(), trash_seconds)? {
        tracing::info!(skill = %skill, id, "deleted demo purged from the trash (trash_seconds passed)");
    }
    Ok(())
}

/// How often the trash is purged after start (a restore checks the time itself).
const PURGE_EVERY: Duration = Duration::from_secs(60);

async fn purge_periodically(store: Arc<SharedStore>, trash_seconds: u64) {
    loop {
        tokio::time::sleep(PURGE_EVERY).await;
        let store = Arc::clone(&store);
        let purged =
            tokio::task::spawn_blocking(move || purge_trash(&mut store.lock(), trash_seconds))
                .await;
        match purged {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                tracing::warn!("cannot purge the trash (tried again in {PURGE_EVERY:?}): {e}")
            }
            // A panicking purge is this task's panic: the shutdown reports it.
            Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
            Err(_) => {}
        }
    }
}

/// When the jobs found unfinished at start are published again (after the first time, at
/// start): a subscriber's session reconnects to a restarted trainer within a few seconds
/// (zenoh retries its connect endpoints every 1 to 4 s), and then sees the final state too.
/// Later, the jobs query lists it.
const REPUBLISH_AFTER_S: [u64; 6] = [1, 2, 4, 8, 16, 30];

async fn republish_restarted(jobs: Arc<Jobs>) {
    let mut waited = 0;
    for at in REPUBLISH_AFTER_S {
        tokio::time::sleep(Duration::from_secs(at - waited)).await;
        waited = at;
        jobs.republish_restarted();
    }
}

/// Publishes what the workers produce until every sender is gone.
async fn publish(session: zenoh::Session, keys: Keys, mut rx: UnboundedReceiver<Outgoing>) {
    while let Some(out) = rx.recv().await {
        let sent = match &out {
            Outgoing::Status(s) => {
                session
                    .put(keys.progress(&s.skill), payload(s))
                    .encoding(encoding::<JobStatus>())
                    .await
            }
            Outgoing::Model(m) => {
                session
                    .put(keys.model(&m.skill), payload(m.as_ref()))
                    .encoding(encoding::<ModelMessage>())
                    .await
            }
        };
        if let Err(e) = sent {
            tracing::warn!(error = %e, "cannot publish");
        }
    }
}
