//! The remote side of `skill`: demonstrations, training jobs and models kept by a
//! skillspring-trainer, over zenoh (`proto/WIRE.md`). Each command opens one short-lived peer
//! session that never listens, asks its questions, closes, and turns every failure into one
//! line naming what failed. This module holds the session; `demos`, `jobs` and `models` the
//! commands.

pub mod demos;
pub mod jobs;
pub mod models;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use skillspring_model::model::ModelError;
use skillspring_proto::keys::{check_name, BadName, Keys};
use skillspring_proto::link::{self, LinkError};
use skillspring_proto::wire::{DemoUpload, ErrorReply, JobState, Message, ShapeError};
use skillspring_proto::TrainingSettings;
use zenoh::query::Querier;
use zenoh::Session;

use crate::connection::{LinkArgs, DEFAULT_TIMEOUT};
use crate::error::CliError;
use jobs::{state_name, Wait};

/// A skill on the trainer, and how to reach it.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct Target {
    /// The skill (1-64 characters from A-Z a-z 0-9 - _ .).
    #[arg(long)]
    pub skill: String,
    #[command(flatten)]
    pub link: LinkArgs,
}

/// Failures of the remote commands, each one line for the user.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Name(#[from] BadName),
    #[error("{}: demo {index}: {source}", path.display())]
    DemoShape {
        path: PathBuf,
        index: usize,
        source: ShapeError,
    },
    #[error("{}: demo {index} of {total} was not added ({}): {source}", path.display(), added_so_far(.added))]
    DemoRefused {
        path: PathBuf,
        index: usize,
        total: usize,
        added: Vec<u64>,
        source: LinkError,
    },
    #[error("{key}: malformed reply: {source}")]
    ReplyShape { key: String, source: ShapeError },
    #[error("{key}: the model received is not usable: {source}")]
    ReplyModel { key: String, source: ModelError },
    #[error("{key}: asked for {asked}, the reply is {got}")]
    ReplyMismatch {
        key: String,
        asked: String,
        got: String,
    },
    #[error("training job {job} of {skill} failed: {message}")]
    JobFailed {
        skill: String,
        job: u64,
        message: String,
    },
    #[error("training job {job} of {skill} was cancelled")]
    JobCancelled { skill: String, job: u64 },
    #[error(
        "{key}: training job {job} is not among the trainer's jobs (it keeps the newest 100 of a skill across restarts: is it another trainer or data directory?)"
    )]
    JobLost { key: String, job: u64 },
    #[error("training job {job} of {skill} is still {} after {timeout:?} (--wait-timeout); it goes on: see `skill job ls --skill {skill}`", state_name(*.state))]
    WaitTimeout {
        skill: String,
        job: u64,
        state: JobState,
        timeout: Duration,
    },
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
}

impl RemoteError {
    /// For a reply on `key` that does not fit the type it should have.
    fn reply_shape(key: &str) -> impl FnOnce(ShapeError) -> RemoteError + '_ {
        move |source| RemoteError::ReplyShape {
            key: key.to_string(),
            source,
        }
    }
}

/// What a failed upload left on the trainer: the demos before it, in order.
fn added_so_far(added: &[u64]) -> String {
    match added {
        [] => "none of the file is stored".to_string(),
        [id] => format!("demo 0 is stored, as id {id}"),
        ids => {
            let ids: Vec<String> = ids.iter().map(u64::to_string).collect();
            format!(
                "demos 0-{} are stored, as ids {}",
                ids.len() - 1,
                ids.join(", ")
            )
        }
    }
}

/// One remote operation on one skill.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    DemoAdd {
        path: PathBuf,
        uploads: Vec<DemoUpload>,
    },
    DemoList,
    DemoGet {
        id: u64,
        output: PathBuf,
    },
    DemoRemove {
        id: u64,
    },
    DemoRestore {
        id: u64,
    },
    Train {
        settings: TrainingSettings,
        wait: Option<Wait>,
    },
    JobList,
    JobCancel {
        job: u64,
    },
    ModelGet {
        version: Option<u64>,
        output: PathBuf,
    },
}

/// Opens a session, does `action` on the target's skill, closes the session.
pub fn run(target: &Target, action: Action) -> Result<(), CliError> {
    check_name("skill", &target.skill).map_err(RemoteError::from)?;
    let keys = Keys::new(target.link.prefix()).map_err(RemoteError::from)?;
    let runtime = skillspring_service::runtime(2).map_err(RemoteError::Runtime)?;
    runtime.block_on(async {
        let session = target.link.open().await.map_err(RemoteError::from)?;
        let remote = Remote {
            session,
            keys,
            skill: target.skill.clone(),
            timeout: target.link.timeout.unwrap_or(DEFAULT_TIMEOUT),
            queriers: Default::default(),
        };
        let result = remote.execute(action).await;
        // Nothing is left to deliver: a failed close changes nothing for the user.
        let _ = remote.session.close().await;
        result
    })
}

/// How long a command waits for the trainer's declarations before it asks anyway: they
/// arrive within a round trip of the session's interest, through a router or from a peer.
const DISCOVERY: Duration = Duration::from_secs(3);

/// A session to the trainer about one skill.
struct Remote {
    session: Session,
    keys: Keys,
    skill: String,
    timeout: Duration,
    /// One querier per key for the whole command: declaring and undeclaring one per query
    /// (a demos file's uploads) let replies through a TLS router go missing.
    queriers: std::sync::Mutex<std::collections::HashMap<String, std::sync::Arc<Querier<'static>>>>,
}

/// The request type of queries that carry no payload.
type NoRequest = ErrorReply;

impl Remote {
    async fn execute(&self, action: Action) -> Result<(), CliError> {
        match action {
            Action::DemoAdd { path, uploads } => self.demo_add(&path, &uploads).await,
            Action::DemoList => self.demo_list().await,
            Action::DemoGet { id, output } => self.demo_get(id, &output).await,
            Action::DemoRemove { id } => self.demo_remove(id).await,
            Action::DemoRestore { id } => self.demo_restore(id).await,
            Action::Train { settings, wait } => self.train(settings, wait).await,
            Action::JobList => self.job_list().await,
            Action::JobCancel { job } => self.job_cancel(job).await,
            Action::ModelGet { version, output } => self.model_get(version, &output).await,
        }
    }

    /// Asks once the trainer is reachable on `key` (a query sent before its declarations
    /// arrived would find nobody to answer and come back empty at once, whatever the timeout),
    /// or after [`DISCOVERY`]: a router's access control hides the trainer from a certificate
    /// it refuses, and that refusal should come back at once, not at the timeout. The query
    /// goes through the querier that waited, whose interest routes it.
    async fn ask<Req: Message, Resp: Message>(
        &self,
        key: &str,
        parameters: &str,
        request: Option<&Req>,
    ) -> Result<Resp, LinkError> {
        let zenoh_error = |e: zenoh::Error| LinkError::Zenoh {
            key: key.to_string(),
            message: e.to_string(),
        };
        let querier = self.querier(key).await.map_err(zenoh_error)?;
        let deadline = Instant::now() + self.timeout.min(DISCOVERY);
        while !querier
            .matching_status()
            .await
            .map_err(zenoh_error)?
            .matching()
            && Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        link::ask_querier(&querier, parameters, request, self.timeout).await
    }

    /// The querier of `key`, declared on first use.
    async fn querier(&self, key: &str) -> Result<std::sync::Arc<Querier<'static>>, zenoh::Error> {
        if let Some(q) = self.queriers.lock().unwrap().get(key) {
            return Ok(std::sync::Arc::clone(q));
        }
        let q = std::sync::Arc::new(
            self.session
                .declare_querier(key.to_string())
                .timeout(self.timeout)
                .await?,
        );
        self.queriers
            .lock()
            .unwrap()
            .insert(key.to_string(), std::sync::Arc::clone(&q));
        Ok(q)
    }

    /// `ask` with no payload and no parameters.
    async fn fetch<Resp: Message>(&self, key: &str) -> Result<Resp, LinkError> {
        self.ask(key, "", None::<&NoRequest>).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_say_what_was_stored_before_a_refusal() {
        assert_eq!(added_so_far(&[]), "none of the file is stored");
        assert_eq!(added_so_far(&[4]), "demo 0 is stored, as id 4");
        assert_eq!(added_so_far(&[4, 5]), "demos 0-1 are stored, as ids 4, 5");
    }
}
