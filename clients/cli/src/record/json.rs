//! `skill record --json`: the recording as one JSON object on stdout, for a program that runs
//! the recorder (Python's `Client.record`). Its fields are docs/recording.md's ("The JSON of
//! `--json`"); every failure after the flags are parsed is one too, with an `error` object
//! whose `kind` says which.

use std::path::PathBuf;

use serde::Serialize;
use skillspring_ingest::record::resample::ResampleError;
use skillspring_ingest::record::{RecordError, RecordedDemo, TrackSummary};

use crate::error::CliError;

/// How a recording ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// --seconds were over.
    Seconds,
    /// Enter, in a terminal.
    Enter,
    /// SIGINT or SIGTERM (Ctrl-C): the demo is kept.
    Signal,
}

impl Stop {
    /// As the progress line says it.
    pub fn said(self) -> &'static str {
        match self {
            Stop::Seconds => "done",
            Stop::Enter => "stopped",
            Stop::Signal => "interrupted (the demo is kept)",
        }
    }
}

/// The object `--json` prints: the demo and what each source sent, or why there is none.
#[derive(Debug, Default, Serialize)]
pub struct Report {
    /// The demo's sampling period, 1 / --rate (s), and the frames' names in the demo's order.
    pub dt: f64,
    pub frames: Vec<String>,
    /// The demo as in a demos file, and its length (`demo`, `ticks`); absent on failure.
    #[serde(flatten)]
    pub recorded: Option<RecordedDemo>,
    /// Whether the demo carries the hand's orientation (`q`, --orientation); false on failure.
    pub orientation: bool,
    /// How the recording ended and after how long (s); null when it did not start.
    pub stopped: Option<Stop>,
    pub seconds: Option<f64>,
    /// Every source, in the order hand, frames, input; empty when it did not start.
    pub tracks: Vec<TrackSummary>,
    /// The demos file written (-o) and the MCAP log (--mcap), when they are.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mcap: Option<PathBuf>,
    pub error: Option<ErrorReport>,
}

/// Why a recording failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// A flag or a source refused before recording (also a bad --smooth window for the demo).
    Usage,
    /// The zenoh session could not be opened, or a subscriber declared.
    Connection,
    /// A sampled source sent fewer than two poses (`label`, `key`, `got` say which).
    NoSamples,
    /// The samples make no demo on one clock: no overlap, under two ticks, a gap over --max-gap-ms.
    Refused,
    /// The MCAP log could not be written.
    Mcap,
    /// The demos file could not be read (--append) or written.
    File,
    /// The trainer did not take the demo (--to-trainer; never in the JSON, which it excludes).
    Trainer,
}

/// The `error` object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorReport {
    /// The message, one line, as `skill` prints it.
    pub error: String,
    pub kind: Kind,
    /// For `no_samples`: the source's label, its key and how many samples it sent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub got: Option<usize>,
}

/// A failure of `skill record`: the CLI's error and its kind (boxed: every step's `Result`
/// carries it).
#[derive(Debug)]
pub struct Failure {
    pub kind: Kind,
    pub error: Box<CliError>,
    /// A silent source: its label, key and samples.
    silent: Option<Box<(String, String, usize)>>,
}

impl Failure {
    pub fn new(kind: Kind, error: impl Into<CliError>) -> Failure {
        Failure {
            kind,
            error: Box::new(error.into()),
            silent: None,
        }
    }

    pub fn usage(message: String) -> Failure {
        Failure::new(Kind::Usage, CliError::Usage(message))
    }

    /// A recorder's error, its kind and the CLI's message (the flags' names where a flag is at
    /// fault).
    pub fn record(e: RecordError) -> Failure {
        let kind = match &e {
            RecordError::Config(_) | RecordError::Source(_) | RecordError::Smooth { .. } => {
                Kind::Usage
            }
            RecordError::Subscribe { .. } => Kind::Connection,
            RecordError::McapLog(_) => Kind::Mcap,
            RecordError::Resample(ResampleError::TooFew { .. }) => Kind::NoSamples,
            RecordError::Resample(_) => Kind::Refused,
        };
        let silent = match &e {
            RecordError::Resample(ResampleError::TooFew { label, key, got }) => {
                Some(Box::new((label.clone(), key.clone(), *got)))
            }
            _ => None,
        };
        let error = match e {
            RecordError::Smooth { window_s, source } => {
                CliError::Usage(format!("--smooth {window_s}: {source}"))
            }
            RecordError::McapLog(e) => CliError::McapLog(e),
            e => CliError::Usage(e.to_string()),
        };
        Failure {
            kind,
            error: Box::new(error),
            silent,
        }
    }

    /// The `error` object.
    pub fn report(&self) -> ErrorReport {
        let (label, key, got) = match self.silent.as_deref().cloned() {
            Some((label, key, got)) => (Some(label), Some(key), Some(got)),
            None => (None, None, None),
        };
        ErrorReport {
            error: self.error.one_line(),
            kind: self.kind,
            label,
            key,
            got,
        }
    }
}
