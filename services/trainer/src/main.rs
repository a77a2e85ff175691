//! `skillspring-trainer`: the service robot users and tools talk to over zenoh. It takes
//! demonstrations (stored durably before they are acknowledged), trains models on a worker pool
//! and publishes them to reproducers. Layout: `config` (file + flags) -> session -> `handlers`
//! (queries) -> `store` (disk) and `jobs` (EM workers).

mod config;
mod handlers;
mod job_store;
mod jobs;
mod store;

use std::process::ExitCode;
use std::sync::{Arc, Mutex};

use clap::Parser;
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, payload, LinkError};
use skillspring_proto::wire::{JobStatus, ModelMessage};
use tokio::sync::mpsc::UnboundedReceiver;

use crate::config::{Args, Config};
use crate::handlers::Context;
use crate::jobs::{Jobs, Outgoing};
use crate::store::Store;

// jemalloc, as the reproducer: it returns freed pages, where glibc's arenas kept them (README, "Soak").
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> ExitCode {
    let args = Args::parse();
    skillspring_service::init_logging();
    match skillspring_service::serve(Config::from_args(args), 2, run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}

#[derive(Debug, thiserror::Error)]
enum RunError {
    #[error("{0}")]
    Prefix(#[from] skillspring_proto::keys::BadName),
    #[error("data directory: {0}")]
    Store(#[from] store::StoreError),
    #[error("{0}")]
    Link(#[from] LinkError),
}

async fn run(config: Config) -> Result<(), RunError> {
    // Taken first, so that a signal during start-up also ends cleanly.
    let mut shutdown = skillspring_service::Shutdown::new();
    let keys = Keys::new(&config.prefix)?;
    let (mut store, anomalies) = Store::open(&config.data_dir)?;
    // Each anomaly says what loading found and what it did about it.
    for a in &anomalies {
        tracing::warn!("{a}");
    }
    // A purge that fails (a file it cannot remove) is tried again every minute.
    if let Err(e) = purge_trash(&mut store, config.trash_seconds) {
        tracing::warn!("cannot purge the trash (tried again in {PURGE_EVERY:?}): {e}");
    }
    let demos: usize = store.skills.values().map(|s| s.demos.len()).sum();
    let models: usize = store.skills.values().map(|s| s.model_versions.len()).sum();
    tracing::info!(data_dir = %config.data_dir.display(), skills = store.skills.len(), demos, models, "data loaded");
    let store = Arc::new(Mutex::new(store));

    let session = config.endpoints.open().await?;
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let jobs = Jobs::new(Arc::clone(&store), tx);
    let workers = jobs.spawn_workers(config.max_concurrent_trainings);
    let ctx = Arc::new(Context {
        keys: keys.clone(),
        store,
        jobs: Arc::clone(&jobs),
        limits: config.limits,
        trash_seconds: config.trash_seconds,
        in_flight: Arc::new(tokio::sync::Semaphore::new(
            config.limits.max_queries_in_flight,
        )),
    });

    let handle = tokio::runtime::Handle::current();
    let mut queryables = Vec::new();
    for key in [
        keys.demos_all(),
        keys.train_all(),
        keys.models_all(),
        keys.reproduce_all(),
    ] {
        let (ctx, handle) = (Arc::clone(&ctx), handle.clone());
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
    let publisher = tokio::spawn(publish(session.clone(), keys.clone(), rx));
    let republisher = tokio::spawn(republish_restarted(Arc::clone(&jobs)));
    let purger = tokio::spawn(purge_periodically(
        Arc::clone(&ctx.store),
        config.trash_seconds,
    ));
    tracing::info!(prefix = %keys.prefix(), listen = ?config.endpoints.listen, connect = ?config.endpoints.connect, zid = %instance, "trainer ready");

    shutdown.signalled().await;
    tracing::info!("shutting down");
    for task in [republisher, purger] {
        task.abort();
        let _ = task.await;
    }
    jobs.stop();
    for w in workers {
        let _ = tokio::task::spawn_blocking(move || w.join()).await;
    }
    for q in queryables {
        let _ = q.undeclare().await;
    }
    let _ = token.undeclare().await;
    drop(ctx);
    drop(jobs);
    // The last statuses are flushed; the publisher ends when the workers' sender is gone.
    if tokio::time::timeout(std::time::Duration::from_secs(2), publisher)
        .await
        .is_err()
    {
        tracing::warn!("gave up flushing publications");
    }
    session.close().await.map_err(LinkError::from)?;
    tracing::info!("stopped");
    Ok(())
}

/// Removes the deleted demos whose trash time has passed, logging each.
fn purge_trash(store: &mut Store, trash_seconds: u64) -> Result<(), store::StoreError> {
    for (skill, id) in store.purge_trash(store::unix_now(), trash_seconds)? {
        tracing::info!(skill = %skill, id, "deleted demo purged from the trash (trash_seconds passed)");
    }
    Ok(())
}

/// How often the trash is purged after start (a restore checks the time itself).
const PURGE_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

async fn purge_periodically(store: Arc<Mutex<Store>>, trash_seconds: u64) {
    loop {
        tokio::time::sleep(PURGE_EVERY).await;
        let store = Arc::clone(&store);
        let purged = tokio::task::spawn_blocking(move || {
            let mut store = store.lock().unwrap_or_else(|p| p.into_inner());
            purge_trash(&mut store, trash_seconds)
        })
        .await;
        if let Ok(Err(e)) = purged {
            tracing::warn!("cannot purge the trash (tried again in {PURGE_EVERY:?}): {e}");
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
        tokio::time::sleep(std::time::Duration::from_secs(at - waited)).await;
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
