//! The tasks a service spawns and joins at shutdown: a queryable's reply tasks ([`Replies`]),
//! and what a joined task's panic said ([`panicked`]).

use std::future::Future;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use skillspring_proto::link::panic_message;
use tokio::runtime::Handle;
use tokio::task::{JoinError, JoinSet};

/// A joined task's panic message; `None` when it ended, or was cancelled (an abort at shutdown
/// is a task's normal end).
pub fn panicked<T>(joined: Result<T, JoinError>) -> Option<String> {
    let panic = joined.err()?.try_into_panic().ok()?;
    Some(panic_message(panic.as_ref()))
}

/// The reply tasks of a queryable: a reply is sent from a task so that zenoh's receive thread
/// never waits on the network. A finished task is reaped at the next spawn, the rest joined by
/// [`Replies::join`]; after it, a late reply is dropped (zenoh finalises its query unanswered)
/// rather than left to a task nobody joins.
pub struct Replies {
    tasks: Mutex<Option<JoinSet<()>>>,
    /// The first reaped task that panicked, reported by `join`.
    first_panic: Mutex<Option<String>>,
}

impl Default for Replies {
    fn default() -> Self {
        Replies {
            tasks: Mutex::new(Some(JoinSet::new())),
            first_panic: Mutex::new(None),
        }
    }
}

/// Poison-tolerant: the sets stay consistent when a holder unwinds.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Replies {
    /// Runs `reply` on `runtime`, after reaping the finished replies.
    pub fn spawn(&self, runtime: &Handle, reply: impl Future<Output = ()> + Send + 'static) {
        let mut tasks = lock(&self.tasks);
        let Some(tasks) = tasks.as_mut() else {
            return;
        };
        while let Some(done) = tasks.try_join_next() {
            if let Some(message) = panicked(done) {
                lock(&self.first_panic).get_or_insert(message);
            }
        }
        tasks.spawn_on(reply, runtime);
    }

    /// Joins the replies in flight for up to `within` (the queryable is gone: no new ones);
    /// those still running then are cancelled. The first panic's message, if one panicked.
    pub async fn join(&self, within: Duration) -> Option<String> {
        let mut first = lock(&self.first_panic).take();
        let Some(mut tasks) = lock(&self.tasks).take() else {
            return first;
        };
        let deadline = tokio::time::Instant::now() + within;
        while let Ok(Some(joined)) = tokio::time::timeout_at(deadline, tasks.join_next()).await {
            first = first.or(panicked(joined));
        }
        if !tasks.is_empty() {
            tracing::warn!(left = tasks.len(), "gave up waiting for reply tasks");
            tasks.abort_all();
            while let Some(joined) = tasks.join_next().await {
                first = first.or(panicked(joined));
            }
        }
        first
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn join_waits_for_the_replies_reports_a_panic_and_refuses_late_ones() {
        let replies = Replies::default();
        let handle = Handle::current();
        let (tx, mut rx) = tokio::sync::mpsc::channel(4);
        for i in 0..3 {
            let tx = tx.clone();
            replies.spawn(&handle, async move {
                tokio::time::sleep(Duration::from_millis(20)).await;
                let _ = tx.send(i).await;
            });
        }
        replies.spawn(&handle, async { panic!("reply 3 broke") });
        let first = replies.join(Duration::from_secs(5)).await;
        assert_eq!(first.as_deref(), Some("reply 3 broke"));
        let mut sent = Vec::new();
        while let Ok(i) = rx.try_recv() {
            sent.push(i);
        }
        sent.sort();
        assert_eq!(
            sent,
            [0, 1, 2],
            "every reply ran to its end before join returned"
        );
        // After join, a reply is dropped, never run.
        replies.spawn(&handle, async move {
            let _ = tx.send(9).await;
        });
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(rx.try_recv().is_err());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_reply_still_running_at_the_bound_is_cancelled() {
        let replies = Replies::default();
        replies.spawn(&Handle::current(), std::future::pending());
        let started = std::time::Instant::now();
        assert_eq!(replies.join(Duration::from_millis(50)).await, None);
        assert!(started.elapsed() < Duration::from_secs(5));
    }
}
