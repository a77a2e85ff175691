//! The CLI's errors: each is one line for the user, exit code 2.

use std::path::PathBuf;

use skillspring_model::model::ModelError;
use skillspring_model::offline::ReproduceError;
use skillspring_model::train::TrainError;
use skillspring_service::file::FileError;

use crate::remote::RemoteError;

/// Errors of the CLI: each is one line for the user, exit code 2.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// A JSON file of docs/formats.md that could not be read or parsed.
    #[error(transparent)]
    File(#[from] FileError<JsonError>),
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Train { path: PathBuf, source: TrainError },
    #[error("{}: {source}", path.display())]
    Model { path: PathBuf, source: ModelError },
    #[error("{}: {source}", path.display())]
    Reproduce {
        path: PathBuf,
        source: ReproduceError,
    },
    /// Boxed: a remote error carries the service's reply and would make every `Result` large.
    #[error(transparent)]
    Remote(Box<RemoteError>),
    #[error("{0}")]
    Usage(String),
    /// An MCAP log that could not be written or read.
    #[error(transparent)]
    McapLog(#[from] skillspring_ingest::mcap_log::McapLogError),
    #[error(transparent)]
    Replay(#[from] skillspring_ingest::replay::ReplayError),
    /// A robot's reproducers did not do what `skill robot` asked.
    #[error(transparent)]
    Control(#[from] skillspring_proto::control::ControlError),
}

/// Why the text of a JSON file was refused.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    #[error(transparent)]
    Syntax(#[from] serde_json::Error),
    /// Said apart: serde_json's own message ("expected value") would not tell the user why.
    #[error("non-finite number at line {line} column {column}: every number must be finite (JSON has no NaN or Infinity)")]
    NonFinite { line: usize, column: usize },
}

impl From<RemoteError> for CliError {
    fn from(e: RemoteError) -> Self {
        CliError::Remote(Box::new(e))
    }
}

impl From<skillspring_proto::link::LinkError> for CliError {
    fn from(e: skillspring_proto::link::LinkError) -> Self {
        RemoteError::from(e).into()
    }
}

impl CliError {
    /// The message as one line, whatever a library's message holds.
    pub fn one_line(&self) -> String {
        let message = self.to_string();
        let lines: Vec<&str> = message
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        lines.join(" ")
    }
}
