//! `skill job` and `skill train --skill`: training jobs on the trainer, started, listed,
//! cancelled, and followed to their end with their progress on stderr.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Subcommand;
use skillspring_proto::link::{decode_payload, LinkError};
use skillspring_proto::wire::{
    CancelRequest, JobList, JobState, JobStatus, TrainAccepted, TrainRequest,
};
use skillspring_proto::TrainingSettings;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use super::{run, Action, Remote, RemoteError, Target};
use crate::error::CliError;

/// How long `train --wait` waits for the job to end.
pub const DEFAULT_WAIT_TIMEOUT: Duration = Duration::from_secs(600);
/// Without progress for this long, `train --wait` asks for the job's state itself, so that a
/// missed publication (e.g. the last one) cannot leave it waiting.
const POLL_PERIOD: Duration = Duration::from_secs(1);
/// How long `train --wait` goes on asking a trainer that does not answer: one that restarts
/// lists the job again (`Failed`, "the trainer restarted", if it was killed), so a restart of
/// a few seconds is waited out; a trainer gone for longer ends the wait with the link's error.
const UNREACHABLE_FOR: Duration = Duration::from_secs(60);
/// Progress messages kept while the terminal is being drawn; older ones are dropped rather
/// than blocking zenoh's receive thread (only the latest state matters).
const PROGRESS_BUFFER: usize = 64;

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

/// What `skill train --skill S --wait` does after the job is accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct Wait {
    pub timeout: Duration,
    /// Where to write the new model when the job is done.
    pub output: Option<PathBuf>,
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

pub fn state_name(state: JobState) -> &'static str {
    match state {
        JobState::Queued => "queued",
        JobState::Running => "running",
        JobState::Done => "done",
        JobState::Failed => "failed",
        JobState::Cancelled => "cancelled",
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

impl Remote {
    pub(super) async fn job_list(&self) -> Result<(), CliError> {
        let key = self.keys.train_jobs(&self.skill);
        let list: JobList = self.fetch(&key).await?;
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
            let mut message = vec![s.message.clone()];
            message.push(convergence(s).trim_start_matches(", ").to_string());
            if !s.warnings.is_empty() {
                message.push(format!("{} warnings", s.warnings.len()));
            }
            message.retain(|m| !m.is_empty());
            println!(
                "{:>6}  {:<9}  {:>9}  {:>16}  {:>7.2} s  {:>7}  {}",
                s.job,
                state_name(s.state),
                format!("{}/{}", s.iteration, s.max_iter),
                log_likelihood(s),
                s.elapsed_s,
                model,
                message.join("; ")
            );
        }
        Ok(())
    }

    pub(super) async fn job_cancel(&self, job: u64) -> Result<(), CliError> {
        let key = self.keys.train_cancel(&self.skill);
        let status: JobStatus = self.ask(&key, "", Some(&CancelRequest { job })).await?;
        println!("job {}: {}", status.job, state_name(status.state));
        Ok(())
    }

    pub(super) async fn train(
        &self,
        settings: TrainingSettings,
        wait: Option<Wait>,
    ) -> Result<(), CliError> {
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
        self.ended(status, wait.output).await
    }

    /// A followed job's end: the model version (and the model written to `output`), or why
    /// it did not finish.
    async fn ended(&self, status: JobStatus, output: Option<PathBuf>) -> Result<(), CliError> {
        let job = status.job;
        match status.state {
            JobState::Done => {
                // Its warnings were printed with the progress (`ProgressView`).
                println!(
                    "job {job}: done, model version {} ({} EM iterations{}, mean log-likelihood {:.6}, {:.1} s)",
                    status.model_version,
                    status.iteration,
                    convergence(&status),
                    status.log_likelihood,
                    status.elapsed_s
                );
                match output {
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
        let mut unreachable_since: Option<Instant> = None;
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
                    let list: JobList = match self.fetch(&jobs_key).await {
                        Ok(list) => list,
                        Err(e @ (LinkError::NoReply { .. } | LinkError::NoAnswer { .. })) => {
                            let since = *unreachable_since.get_or_insert_with(|| {
                                view.note(&format!("the trainer does not answer ({e}); waiting up to {UNREACHABLE_FOR:?} for it to come back"));
                                Instant::now()
                            });
                            if since.elapsed() >= UNREACHABLE_FOR {
                                return Err(e.into());
                            }
                            last_heard = Instant::now();
                            continue;
                        }
                        Err(e) => return Err(e.into()),
                    };
                    if unreachable_since.take().is_some() {
                        view.note("the trainer answers again");
                    }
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
}

/// Training progress on stderr: a bar redrawn in place on a terminal, otherwise a line at every
/// change of state and every 10 EM iterations.
struct ProgressView {
    terminal: bool,
    drawn: bool,
    printed: Option<(JobState, u64)>,
    /// The job's warnings printed so far (a job's list only grows).
    warned: usize,
}

const BAR_WIDTH: u64 = 30;
const LINE_EVERY: u64 = 10;

impl ProgressView {
    fn new(terminal: bool) -> Self {
        ProgressView {
            terminal,
            drawn: false,
            printed: None,
            warned: 0,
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
        for warning in s.warnings.iter().skip(self.warned) {
            self.note(warning);
        }
        self.warned = self.warned.max(s.warnings.len());
    }

    /// A line about the wait itself, under the bar.
    fn note(&mut self, line: &str) {
        self.finish();
        eprintln!("{line}");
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
        "job {} {:<9} [{}{}] {}/{}{}  mean log-likelihood {}  {:.2} s",
        s.job,
        state_name(s.state),
        "#".repeat(filled as usize),
        "-".repeat((BAR_WIDTH - filled) as usize),
        s.iteration,
        s.max_iter,
        convergence(s),
        log_likelihood(s),
        s.elapsed_s
    )
}

/// `, not converged (EM stopped at max_iter)` for a job done at the iteration cap, else empty.
fn convergence(s: &JobStatus) -> &'static str {
    if s.state == JobState::Done && !s.converged {
        ", not converged (EM stopped at max_iter)"
    } else {
        ""
    }
}

fn plain_line(s: &JobStatus) -> String {
    format!(
        "job {} {}: iteration {}/{}{}, mean log-likelihood {}, {:.2} s",
        s.job,
        state_name(s.state),
        s.iteration,
        s.max_iter,
        convergence(s),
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
            converged: true,
            warnings: Vec::new(),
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
        assert!(!done.contains("converged"), "{done}");
    }

    #[test]
    fn a_job_done_at_the_iteration_cap_says_it_did_not_converge() {
        let capped = JobStatus {
            converged: false,
            ..status(JobState::Done, 99)
        };
        let not = "99/100, not converged (EM stopped at max_iter)";
        assert!(bar_line(&capped).contains(not), "{}", bar_line(&capped));
        assert!(plain_line(&capped).contains(not), "{}", plain_line(&capped));
        // Still running at 99 is not a verdict.
        let running = JobStatus {
            converged: false,
            ..status(JobState::Running, 99)
        };
        assert!(!plain_line(&running).contains("converged"));
    }
}
