//! The remote side of `skill`: demonstrations, training jobs and models kept by a
//! skillspring-trainer, over zenoh (`proto/WIRE.md`). Each command opens one short-lived peer
//! session that never listens, asks its questions, closes, and turns every failure into one
//! line naming what failed.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, Subcommand};
use skillspring_model::model::ModelError;
use skillspring_model::TrainedModel;
use skillspring_proto::keys::{check_name, BadName, Keys, DEFAULT_PREFIX};
use skillspring_proto::link::{self, decode_payload, Endpoints, LinkError};
use skillspring_proto::wire::{
    new_request_id, CancelRequest, DemoAdded, DemoDeleted, DemoList, DemoUpload, ErrorReply,
    JobList, JobState, JobStatus, Message, ModelMessage, ShapeError, TrainAccepted, TrainRequest,
    WireDemo,
};
use skillspring_proto::{DemosFile, TrainingSettings};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::io::{read_json, write_json};
use crate::CliError;

/// Where a session connects when given neither `--connect` nor `--zenoh-config`: a trainer (or
/// a router) on this host, at the port `deploy/zenoh-peer.json5` listens on.
pub const DEFAULT_CONNECT: &str = skillspring_proto::link::DEFAULT_ENDPOINT;
/// How long to wait for the service to be reachable, and then for each reply.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);
/// How long `train --wait` waits for the job to end.
pub const DEFAULT_WAIT_TIMEOUT: Duration = Duration::from_secs(600);
/// Without progress for this long, `train --wait` asks for the job's state itself, so that a
/// missed publication (e.g. the last one) cannot leave it waiting.
const POLL_PERIOD: Duration = Duration::from_secs(1);
/// Progress messages kept while the terminal is being drawn; older ones are dropped rather
/// than blocking zenoh's receive thread (only the latest state matters).
const PROGRESS_BUFFER: usize = 64;

/// How to reach the services.
#[derive(Args, Clone, Debug, Default, PartialEq)]
pub struct LinkArgs {
    /// Zenoh endpoint of the trainer or of a router, repeatable
    /// [default: tcp/127.0.0.1:7447 unless --zenoh-config is given].
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub connect: Vec<String>,
    /// A zenoh configuration file (json5) for the session; --connect overrides its connect
    /// endpoints. `skill` never listens, whatever the file says.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Key prefix of the services [default: skill].
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds to wait for the service to be reachable and for each reply [default: 10].
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub timeout: Option<Duration>,
}

impl LinkArgs {
    /// The flags given, for refusing them where they do not apply.
    pub fn given(&self) -> Vec<&'static str> {
        let mut given = Vec::new();
        if !self.connect.is_empty() {
            given.push("--connect");
        }
        if self.zenoh_config.is_some() {
            given.push("--zenoh-config");
        }
        if self.prefix.is_some() {
            given.push("--prefix");
        }
        if self.timeout.is_some() {
            given.push("--timeout");
        }
        given
    }

    /// The session's endpoints: peer mode (unless a configuration file says otherwise),
    /// connecting where told, listening nowhere.
    pub fn endpoints(&self) -> Endpoints {
        let connect = if self.connect.is_empty() && self.zenoh_config.is_none() {
            vec![DEFAULT_CONNECT.to_string()]
        } else {
            self.connect.clone()
        };
        Endpoints {
            mode: self.zenoh_config.is_none().then(|| "peer".to_string()),
            listen: vec![],
            connect,
            config_file: self.zenoh_config.clone(),
        }
    }
}

/// A zenoh endpoint such as `tcp/10.0.0.5:7447`.
pub fn parse_endpoint(s: &str) -> Result<String, String> {
    s.parse::<zenoh::config::EndPoint>()
        .map(|_| s.to_string())
        .map_err(|_| {
            format!("`{s}` is not a zenoh endpoint: use PROTOCOL/ADDRESS, e.g. tcp/10.0.0.5:7447")
        })
}

/// zenoh's messages end with the place in its sources they were made (` at /.../lib.rs:1486.`),
/// which says nothing to a user.
fn without_source_locations(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(at) = rest.find(" at ") {
        let after = &rest[at + 4..];
        let token_end = after.find(char::is_whitespace).unwrap_or(after.len());
        let token = after[..token_end].trim_end_matches('.');
        let is_location = token
            .rsplit_once(".rs:")
            .is_some_and(|(_, line)| !line.is_empty() && line.chars().all(|c| c.is_ascii_digit()));
        if is_location {
            out.push_str(&rest[..at]);
            rest = &after[token_end..];
        } else {
            out.push_str(&rest[..at + 4]);
            rest = after;
        }
    }
    out.push_str(rest);
    out
}

/// A positive, finite number of seconds.
pub fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    // The upper bound keeps Duration and Instant arithmetic from overflowing.
    if !(v > 0.0 && v <= 1e9) {
        return Err(format!("`{s}`: need a number of seconds above 0"));
    }
    Ok(Duration::from_secs_f64(v))
}

/// A skill on the trainer, and how to reach it.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct Target {
    /// The skill (1-64 characters from A-Z a-z 0-9 - _ .).
    #[arg(long)]
    pub skill: String,
    #[command(flatten)]
    pub link: LinkArgs,
}

#[derive(Subcommand)]
pub enum DemoCommand {
    /// Upload every demonstration of a demos file to a skill, in order; prints the id the
    /// trainer gave each, and stops at the first one it refuses.
    Add {
        #[command(flatten)]
        target: Target,
        /// Demonstrations (`*.demos.json`, see FORMATS.md).
        demos: PathBuf,
    },
    /// List a skill's stored demonstrations: id, samples, dimension.
    #[command(visible_alias = "list")]
    Ls {
        #[command(flatten)]
        target: Target,
    },
    /// Download one stored demonstration as a demos file (with one demo).
    Get {
        #[command(flatten)]
        target: Target,
        id: u64,
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
    /// Delete one stored demonstration.
    #[command(visible_alias = "delete")]
    Rm {
        #[command(flatten)]
        target: Target,
        id: u64,
    },
}

#[derive(Subcommand)]
pub enum JobCommand {
    /// List a skill's training jobs: state, EM iteration, log-likelihood, model version.
    #[command(visible_alias = "list")]
    Ls {
        #[command(flatten)]
        target: Target,
    },
    /// Cancel a queued or running training job (ids from `skill train --skill` or `job ls`).
    Cancel {
        #[command(flatten)]
        target: Target,
        job: u64,
    },
}

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Download a trained model as a model file for `skill reproduce` (the latest version
    /// unless --version).
    Get {
        #[command(flatten)]
        target: Target,
        /// The model version (1, 2, ... per skill).
        #[arg(long)]
        version: Option<u64>,
        /// Where to write the model (`*.model.json`).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
}

/// What `skill train --skill S --wait` does after the job is accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct Wait {
    pub timeout: Duration,
    /// Where to write the new model when the job is done.
    pub output: Option<PathBuf>,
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
        "{key}: training job {job} is not among the trainer's jobs (was the trainer restarted?)"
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

/// How far a job has got: queued, then running through the EM iterations, then ended.
fn progress_rank(s: &JobStatus) -> (u8, u64) {
    let stage = match s.state {
        JobState::Queued => 0,
        JobState::Running => 1,
        JobState::Done | JobState::Failed | JobState::Cancelled => 2,
    };
    (stage, s.iteration)
}

fn state_name(state: JobState) -> &'static str {
    match state {
        JobState::Queued => "queued",
        JobState::Running => "running",
        JobState::Done => "done",
        JobState::Failed => "failed",
        JobState::Cancelled => "cancelled",
    }
}

/// The upload of every demo of a demos file, in order; a demo whose rows do not fit its first
/// row fails with its index.
pub fn uploads(file: &DemosFile) -> Result<Vec<DemoUpload>, (usize, ShapeError)> {
    file.demos
        .iter()
        .enumerate()
        .map(|(index, demo)| {
            Ok(DemoUpload {
                dt: file.dt,
                frame_names: file.frames.clone(),
                demo: WireDemo::from_demo(demo).map_err(|e| (index, e))?,
                request_id: 0,
            })
        })
        .collect()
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

impl DemoCommand {
    pub fn run(self) -> Result<(), CliError> {
        match self {
            DemoCommand::Add { target, demos } => {
                // Read and convert the whole file first: a bad demo 3 must not leave 0-2 stored.
                let file: DemosFile = read_json(&demos)?;
                let uploads = uploads(&file).map_err(|(index, source)| RemoteError::DemoShape {
                    path: demos.clone(),
                    index,
                    source,
                })?;
                run(
                    &target,
                    Action::DemoAdd {
                        path: demos,
                        uploads,
                    },
                )
            }
            DemoCommand::Ls { target } => run(&target, Action::DemoList),
            DemoCommand::Get { target, id, output } => run(&target, Action::DemoGet { id, output }),
            DemoCommand::Rm { target, id } => run(&target, Action::DemoRemove { id }),
        }
    }
}

impl JobCommand {
    pub fn run(self) -> Result<(), CliError> {
        match self {
            JobCommand::Ls { target } => run(&target, Action::JobList),
            JobCommand::Cancel { target, job } => run(&target, Action::JobCancel { job }),
        }
    }
}

impl ModelCommand {
    pub fn run(self) -> Result<(), CliError> {
        match self {
            ModelCommand::Get {
                target,
                version,
                output,
            } => run(&target, Action::ModelGet { version, output }),
        }
    }
}

/// Opens a session, does `action` on the target's skill, closes the session.
pub fn run(target: &Target, action: Action) -> Result<(), CliError> {
    check_name("skill", &target.skill).map_err(RemoteError::from)?;
    let keys = Keys::new(target.link.prefix.as_deref().unwrap_or(DEFAULT_PREFIX))
        .map_err(RemoteError::from)?;
    // zenoh's blocking calls panic inside a current-thread runtime: use worker threads.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(RemoteError::Runtime)?;
    runtime.block_on(async {
        let session = open(&target.link).await.map_err(RemoteError::from)?;
        let remote = Remote {
            session,
            keys,
            skill: target.skill.clone(),
            timeout: target.link.timeout.unwrap_or(DEFAULT_TIMEOUT),
        };
        let result = remote.execute(action).await;
        // Nothing is left to deliver: a failed close changes nothing for the user.
        let _ = remote.session.close().await;
        result
    })
}

async fn open(link: &LinkArgs) -> Result<Session, LinkError> {
    let clean = |e: LinkError| match e {
        LinkError::Config(m) => LinkError::Config(without_source_locations(&m)),
        other => other,
    };
    let mut config = link.endpoints().config().map_err(clean)?;
    // A short-lived client answers nothing; a file written for the trainer would otherwise
    // make it listen on the trainer's port and fail.
    config
        .insert_json5("listen/endpoints", "[]")
        .map_err(|e| LinkError::Config(without_source_locations(&e.to_string())))?;
    zenoh::open(config)
        .await
        .map_err(|e| LinkError::Open(without_source_locations(&e.to_string())))
}

struct Remote {
    session: Session,
    keys: Keys,
    skill: String,
    timeout: Duration,
}

/// The request type of queries that carry no payload.
type NoRequest = ErrorReply;

impl Remote {
    async fn execute(&self, action: Action) -> Result<(), CliError> {
        match action {
            Action::DemoAdd { path, uploads } => self.demo_add(&path, &uploads).await,
            Action::DemoList => self.demo_list().await,
            Action::DemoGet { id, output } => self.demo_get(id, &output).await,
            Action::DemoRemove { id } => {
                let key = self.keys.demo_delete(&self.skill, id);
                let reply: DemoDeleted = self.ask(&key, "", None::<&NoRequest>).await?;
                println!("deleted demo {} of {}", reply.id, self.skill);
                Ok(())
            }
            Action::Train { settings, wait } => self.train(settings, wait).await,
            Action::JobList => self.job_list().await,
            Action::JobCancel { job } => {
                let key = self.keys.train_cancel(&self.skill);
                let status: JobStatus = self.ask(&key, "", Some(&CancelRequest { job })).await?;
                println!("job {}: {}", status.job, state_name(status.state));
                Ok(())
            }
            Action::ModelGet { version, output } => self.model_get(version, &output).await,
        }
    }

    /// Asks once the trainer is reachable on `key`: a query sent before its declarations
    /// arrived would find nobody to answer and come back empty at once, whatever the timeout.
    async fn ask<Req: Message, Resp: Message>(
        &self,
        key: &str,
        parameters: &str,
        request: Option<&Req>,
    ) -> Result<Resp, LinkError> {
        self.wait_for_answerer(key).await?;
        link::ask(&self.session, key, parameters, request, self.timeout).await
    }

    async fn wait_for_answerer(&self, key: &str) -> Result<(), LinkError> {
        let zenoh_error = |e: zenoh::Error| LinkError::Zenoh {
            key: key.to_string(),
            message: e.to_string(),
        };
        let querier = self
            .session
            .declare_querier(key)
            .await
            .map_err(zenoh_error)?;
        let deadline = Instant::now() + self.timeout;
        let found = loop {
            if querier
                .matching_status()
                .await
                .map_err(zenoh_error)?
                .matching()
            {
                break true;
            }
            if Instant::now() >= deadline {
                break false;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let _ = querier.undeclare().await;
        if found {
            Ok(())
        } else {
            Err(LinkError::NoReply {
                key: key.to_string(),
                timeout: self.timeout,
            })
        }
    }

    async fn demo_add(&self, path: &Path, uploads: &[DemoUpload]) -> Result<(), CliError> {
        let key = self.keys.demo_add(&self.skill);
        let mut added = Vec::with_capacity(uploads.len());
        for (index, upload) in uploads.iter().enumerate() {
            // One request id per demo, kept across the retry: a demo whose reply was lost
            // (timeout) is answered again, not stored twice.
            let upload = DemoUpload {
                request_id: new_request_id(),
                ..upload.clone()
            };
            let mut reply = self.ask::<_, DemoAdded>(&key, "", Some(&upload)).await;
            if let Err(LinkError::NoReply { .. }) = reply {
                eprintln!("demo {index}: no reply in time, sending it again");
                reply = self.ask::<_, DemoAdded>(&key, "", Some(&upload)).await;
            }
            match reply {
                Ok(reply) => {
                    println!("demo {index}: id {} ({} samples)", reply.id, reply.samples);
                    added.push(reply.id);
                }
                Err(source) => {
                    return Err(RemoteError::DemoRefused {
                        path: path.to_path_buf(),
                        index,
                        total: uploads.len(),
                        added,
                        source,
                    }
                    .into())
                }
            }
        }
        eprintln!(
            "added {} demos from {} to {}",
            added.len(),
            path.display(),
            self.skill
        );
        Ok(())
    }

    async fn demo_list(&self) -> Result<(), CliError> {
        let key = self.keys.demo_list(&self.skill);
        let list: DemoList = self.ask(&key, "", None::<&NoRequest>).await?;
        eprintln!(
            "{}: {} demos, dt {} s, frames: {}",
            list.skill,
            list.demos.len(),
            list.dt,
            list.frame_names.join(", ")
        );
        println!("{:>8}  {:>8}  {:>4}", "id", "samples", "dim");
        for d in &list.demos {
            println!("{:>8}  {:>8}  {:>4}", d.id, d.samples, d.dim);
        }
        Ok(())
    }

    async fn demo_get(&self, id: u64, output: &Path) -> Result<(), CliError> {
        let key = self.keys.demo_get(&self.skill, id);
        let upload: DemoUpload = self.ask(&key, "", None::<&NoRequest>).await?;
        let demo = upload
            .demo
            .to_demo()
            .map_err(|source| RemoteError::ReplyShape {
                key: key.clone(),
                source,
            })?;
        let samples = demo.x.len();
        let file = DemosFile {
            dt: upload.dt,
            frames: upload.frame_names,
            demos: vec![demo],
        };
        write_json(output, &file)?;
        eprintln!(
            "wrote demo {id} of {} ({samples} samples) to {}",
            self.skill,
            output.display()
        );
        Ok(())
    }

    async fn job_list(&self) -> Result<(), CliError> {
        let key = self.keys.train_jobs(&self.skill);
        let list: JobList = self.ask(&key, "", None::<&NoRequest>).await?;
        println!(
            "{:>6}  {:<9}  {:>9}  {:>16}  {:>9}  {:>7}  message",
            "job", "state", "iteration", "log-likelihood", "elapsed", "model"
        );
        for s in &list.jobs {
            let model = if s.model_version == 0 {
                "-".to_string()
            } else {
                s.model_version.to_string()
            };
            println!(
                "{:>6}  {:<9}  {:>9}  {:>16}  {:>7.2} s  {:>7}  {}",
                s.job,
                state_name(s.state),
                format!("{}/{}", s.iteration, s.max_iter),
                log_likelihood(s),
                s.elapsed_s,
                model,
                s.message
            );
        }
        Ok(())
    }

    async fn train(&self, settings: TrainingSettings, wait: Option<Wait>) -> Result<(), CliError> {
        let key = self.keys.train(&self.skill);
        let Some(wait) = wait else {
            let accepted: TrainAccepted =
                self.ask(&key, "", Some(&TrainRequest { settings })).await?;
            println!("job {}", accepted.job);
            eprintln!(
                "training {} on the trainer: follow it with `skill job ls --skill {}`",
                self.skill, self.skill
            );
            return Ok(());
        };
        // Subscribe before asking, so that no progress of the new job comes before we listen.
        let progress = self
            .session
            .declare_subscriber(self.keys.progress(&self.skill))
            .with(RingChannel::new(PROGRESS_BUFFER))
            .await
            .map_err(|e| LinkError::Zenoh {
                key: self.keys.progress(&self.skill),
                message: e.to_string(),
            })
            .map_err(RemoteError::from)?;
        let accepted: TrainAccepted = self.ask(&key, "", Some(&TrainRequest { settings })).await?;
        let job = accepted.job;
        println!("job {job}");
        let mut view = ProgressView::new(std::io::stderr().is_terminal());
        let mut last = None;
        let outcome = tokio::time::timeout(
            wait.timeout,
            self.follow(job, &progress, &mut view, &mut last),
        )
        .await;
        view.finish();
        let _ = progress.undeclare().await;
        let status = match outcome {
            Ok(status) => status?,
            Err(_) => {
                return Err(RemoteError::WaitTimeout {
                    skill: self.skill.clone(),
                    job,
                    state: last.map_or(JobState::Queued, |s: JobStatus| s.state),
                    timeout: wait.timeout,
                }
                .into())
            }
        };
        match status.state {
            JobState::Done => {
                println!(
                    "job {job}: done, model version {} ({} EM iterations, mean log-likelihood {:.6}, {:.1} s)",
                    status.model_version, status.iteration, status.log_likelihood, status.elapsed_s
                );
                match wait.output {
                    Some(output) => self.model_get(Some(status.model_version), &output).await,
                    None => Ok(()),
                }
            }
            JobState::Failed => Err(RemoteError::JobFailed {
                skill: self.skill.clone(),
                job,
                message: status.message,
            }
            .into()),
            // `follow` returns final states only.
            _ => Err(RemoteError::JobCancelled {
                skill: self.skill.clone(),
                job,
            }
            .into()),
        }
    }

    /// Shows the job's progress until it ends, from its publications or, when none came for a
    /// while, from the trainer's list of jobs; `last` keeps the latest state seen.
    async fn follow(
        &self,
        job: u64,
        progress: &Subscriber<RingChannelHandler<Sample>>,
        view: &mut ProgressView,
        last: &mut Option<JobStatus>,
    ) -> Result<JobStatus, RemoteError> {
        let jobs_key = self.keys.train_jobs(&self.skill);
        let mut progress_open = true;
        let mut last_heard = Instant::now();
        loop {
            let poll_at = tokio::time::Instant::from_std(last_heard + POLL_PERIOD);
            let status = tokio::select! {
                received = progress.recv_async(), if progress_open => match received {
                    Ok(sample) => {
                        match decode_payload::<JobStatus>(Some(sample.encoding()), Some(sample.payload())) {
                            Ok(s) if s.job == job && s.skill == self.skill => s,
                            // Another job of the skill, or a message this version cannot read.
                            _ => continue,
                        }
                    }
                    Err(_) => {
                        progress_open = false;
                        continue;
                    }
                },
                () = tokio::time::sleep_until(poll_at) => {
                    let list: JobList = self.ask(&jobs_key, "", None::<&NoRequest>).await?;
                    match list.jobs.into_iter().find(|s| s.job == job) {
                        Some(s) => s,
                        None => return Err(RemoteError::JobLost { key: jobs_key, job }),
                    }
                }
            };
            last_heard = Instant::now();
            if status.state.is_final() {
                view.show(&status);
                return Ok(status);
            }
            if last
                .as_ref()
                .is_some_and(|l| progress_rank(l) > progress_rank(&status))
            {
                // Publications from the trainer's threads may arrive out of order.
                continue;
            }
            view.show(&status);
            *last = Some(status);
        }
    }

    async fn model_get(&self, version: Option<u64>, output: &Path) -> Result<(), CliError> {
        let key = self.keys.model(&self.skill);
        let parameters = version.map(|v| format!("version={v}")).unwrap_or_default();
        let reply: ModelMessage = self.ask(&key, &parameters, None::<&NoRequest>).await?;
        let mismatch = |asked: String, got: String| RemoteError::ReplyMismatch {
            key: key.clone(),
            asked,
            got,
        };
        if reply.skill != self.skill {
            return Err(mismatch(
                format!("skill {}", self.skill),
                format!("skill {}", reply.skill),
            )
            .into());
        }
        if let Some(v) = version.filter(|&v| v != reply.version) {
            return Err(
                mismatch(format!("version {v}"), format!("version {}", reply.version)).into(),
            );
        }
        let file = reply
            .model
            .to_model_file()
            .map_err(|source| RemoteError::ReplyShape {
                key: key.clone(),
                source,
            })?;
        // Only a model `skill reproduce` accepts is worth a file.
        let model = TrainedModel::from_file(&file).map_err(|source| RemoteError::ReplyModel {
            key: key.clone(),
            source,
        })?;
        write_json(output, &file)?;
        eprintln!(
            "wrote model version {} of {} (K={}, {} frames, {}-D) to {}",
            reply.version,
            self.skill,
            model.gmm.components(),
            model.gmm.frames(),
            model.gmm.out_dim(),
            output.display()
        );
        Ok(())
    }
}

/// Training progress on stderr: a bar redrawn in place on a terminal, otherwise a line at every
/// change of state and every 10 EM iterations.
struct ProgressView {
    terminal: bool,
    drawn: bool,
    printed: Option<(JobState, u64)>,
}

const BAR_WIDTH: u64 = 30;
const LINE_EVERY: u64 = 10;

impl ProgressView {
    fn new(terminal: bool) -> Self {
        ProgressView {
            terminal,
            drawn: false,
            printed: None,
        }
    }

    fn show(&mut self, s: &JobStatus) {
        if self.terminal {
            let mut err = std::io::stderr().lock();
            // `\x1b[K` clears what a longer previous line left.
            let _ = write!(err, "\r{}\x1b[K", bar_line(s));
            let _ = err.flush();
            self.drawn = true;
        } else {
            let due = match self.printed {
                None => true,
                Some((state, iteration)) => {
                    state != s.state || s.iteration >= iteration + LINE_EVERY
                }
            };
            if due {
                eprintln!("{}", plain_line(s));
                self.printed = Some((s.state, s.iteration));
            }
        }
    }

    fn finish(&mut self) {
        if self.drawn {
            eprintln!();
            self.drawn = false;
        }
    }
}

fn bar_line(s: &JobStatus) -> String {
    let filled = if s.state == JobState::Done {
        BAR_WIDTH
    } else {
        (s.iteration.min(s.max_iter) * BAR_WIDTH)
            .checked_div(s.max_iter)
            .unwrap_or(0)
    };
    format!(
        "job {} {:<9} [{}{}] {}/{}  mean log-likelihood {}  {:.2} s",
        s.job,
        state_name(s.state),
        "#".repeat(filled as usize),
        "-".repeat((BAR_WIDTH - filled) as usize),
        s.iteration,
        s.max_iter,
        log_likelihood(s),
        s.elapsed_s
    )
}

fn plain_line(s: &JobStatus) -> String {
    format!(
        "job {} {}: iteration {}/{}, mean log-likelihood {}, {:.2} s",
        s.job,
        state_name(s.state),
        s.iteration,
        s.max_iter,
        log_likelihood(s),
        s.elapsed_s
    )
}

/// The mean log-likelihood, or `-` before the first EM iteration (the trainer sends NaN then).
fn log_likelihood(s: &JobStatus) -> String {
    if s.iteration == 0 || !s.log_likelihood.is_finite() {
        "-".to_string()
    } else {
        format!("{:.6}", s.log_likelihood)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skillspring_proto::{Demo, FrameMatrix, FrameOffset, FrameSpec};

    fn demo(rows: Vec<Vec<f64>>) -> Demo {
        Demo {
            t: None,
            x: rows,
            dx: None,
            ddx: None,
            input: None,
            frames: vec![FrameSpec {
                a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
                b: FrameOffset::Constant(vec![0.5, -0.5]),
            }],
        }
    }

    #[test]
    fn every_demo_becomes_an_upload_with_the_files_dt_and_frames() {
        let file = DemosFile {
            dt: 0.02,
            frames: vec!["goal".into()],
            demos: vec![
                demo(vec![vec![0.0, 1.0], vec![2.0, 3.0], vec![4.0, 5.0]]),
                demo(vec![vec![1.0, 1.0], vec![2.0, 2.0]]),
            ],
        };
        let up = uploads(&file).unwrap();
        assert_eq!(up.len(), 2);
        assert_eq!(up[0].dt, 0.02);
        assert_eq!(up[0].frame_names, vec!["goal".to_string()]);
        assert_eq!((up[0].demo.samples, up[0].demo.dim), (3, 2));
        assert_eq!(up[0].demo.x, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(up[0].demo.frames[0].a, vec![1.0, 0.0, 0.0, 1.0]);
        assert_eq!(up[0].demo.frames[0].b, vec![0.5, -0.5]);
        assert_eq!(up[1].demo.samples, 2);
        // Back to the file form unchanged (what `demo get` writes).
        assert_eq!(up[1].demo.to_demo().unwrap(), file.demos[1]);
    }

    #[test]
    fn a_ragged_demo_is_reported_by_its_index() {
        let file = DemosFile {
            dt: 0.01,
            frames: vec!["goal".into()],
            demos: vec![
                demo(vec![vec![0.0, 1.0], vec![2.0, 3.0]]),
                demo(vec![vec![0.0, 1.0], vec![2.0]]),
            ],
        };
        let (index, e) = uploads(&file).unwrap_err();
        assert_eq!(index, 1);
        assert_eq!(e.to_string(), "x row 1 has 1 entries but 2 were expected");
    }

    #[test]
    fn seconds_must_be_positive_and_finite() {
        assert_eq!(parse_seconds("1.5"), Ok(Duration::from_millis(1500)));
        for bad in ["0", "-1", "NaN", "inf", "1e300", "ten", ""] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn sessions_default_to_a_local_peer_that_never_listens() {
        let e = LinkArgs::default().endpoints();
        assert_eq!(e.mode.as_deref(), Some("peer"));
        assert_eq!(e.connect, vec![DEFAULT_CONNECT.to_string()]);
        assert!(e.listen.is_empty());
        let with_file = LinkArgs {
            zenoh_config: Some("z.json5".into()),
            ..Default::default()
        };
        // The file's mode and endpoints rule unless flags are given.
        assert_eq!(with_file.endpoints().mode, None);
        assert!(with_file.endpoints().connect.is_empty());
        let two = LinkArgs {
            connect: vec!["tcp/10.0.0.1:7447".into(), "tcp/10.0.0.2:7447".into()],
            ..Default::default()
        };
        assert_eq!(two.endpoints().connect.len(), 2);
        assert_eq!(two.given(), vec!["--connect"]);
    }

    fn status(state: JobState, iteration: u64) -> JobStatus {
        JobStatus {
            skill: "pour".into(),
            job: 3,
            state,
            iteration,
            max_iter: 100,
            log_likelihood: 1.5,
            elapsed_s: 0.25,
            model_version: 0,
            message: String::new(),
        }
    }

    #[test]
    fn the_bar_fills_with_the_iterations_and_is_full_when_done() {
        let half = bar_line(&status(JobState::Running, 50));
        assert!(
            half.contains(&format!("[{}{}]", "#".repeat(15), "-".repeat(15))),
            "{half}"
        );
        assert!(half.contains("50/100"), "{half}");
        // EM stops early when it converges: done is still a full bar.
        let done = bar_line(&status(JobState::Done, 37));
        assert!(done.contains(&format!("[{}]", "#".repeat(30))), "{done}");
    }

    #[test]
    fn endpoints_are_checked_and_zenoh_source_locations_dropped() {
        assert!(parse_endpoint("tcp/10.0.0.5:7447").is_ok());
        assert!(parse_endpoint("10.0.0.5")
            .unwrap_err()
            .contains("PROTOCOL/ADDRESS"));
        assert_eq!(
            without_source_locations(
                "z.json5: expected identifier at /root/.cargo/registry/src/x/zenoh-config-1.10.2/src/lib.rs:1486."
            ),
            "z.json5: expected identifier"
        );
        assert_eq!(
            without_source_locations("Unable to connect at all at 10.0.0.1"),
            "Unable to connect at all at 10.0.0.1"
        );
    }

    #[test]
    fn errors_say_what_was_stored_before_a_refusal() {
        assert_eq!(added_so_far(&[]), "none of the file is stored");
        assert_eq!(added_so_far(&[4]), "demo 0 is stored, as id 4");
        assert_eq!(added_so_far(&[4, 5]), "demos 0-1 are stored, as ids 4, 5");
    }
}
