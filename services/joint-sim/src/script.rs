//! The JSON scripts joint-sim reads at start (`--script` pushes, `--wrist` turns): a list of
//! timed entries for effectors; every error names the file and, past parsing, the entry.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    #[error("{kind} {}: {source}", path.display())]
    Read {
        kind: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{kind} {}: expected a JSON list of {expected}: {source}", path.display())]
    Parse {
        kind: &'static str,
        path: PathBuf,
        expected: &'static str,
        source: serde_json::Error,
    },
    #[error("{kind} {} entry {index}: {reason}", path.display())]
    Entry {
        kind: &'static str,
        path: PathBuf,
        index: usize,
        reason: String,
    },
}

/// A script's entries, each with its time `t` (>= 0 s) and effector (below `effectors`)
/// checked, then turned into what the loop reads by `check` (its error names the entry).
/// `kind` names the script in errors ("script", "wrist script"), `expected` its entries.
pub fn read_entries<E: DeserializeOwned + Timed, T>(
    path: &Path,
    kind: &'static str,
    expected: &'static str,
    effectors: usize,
    mut check: impl FnMut(E) -> Result<T, String>,
) -> Result<Vec<T>, ScriptError> {
    let text = std::fs::read(path).map_err(|source| ScriptError::Read {
        kind,
        path: path.to_path_buf(),
        source,
    })?;
    let entries: Vec<E> = serde_json::from_slice(&text).map_err(|source| ScriptError::Parse {
        kind,
        path: path.to_path_buf(),
        expected,
        source,
    })?;
    entries
        .into_iter()
        .enumerate()
        .map(|(index, e)| {
            let (t, effector) = (e.t(), e.effector());
            let checked = if !(t >= 0.0 && t.is_finite()) {
                Err(format!("t must be a time >= 0 in seconds, got {t}"))
            } else if effector >= effectors {
                Err(format!(
                    "effector {effector} does not exist: this robot has {effectors} (0-based)"
                ))
            } else {
                check(e)
            };
            checked.map_err(|reason| ScriptError::Entry {
                kind,
                path: path.to_path_buf(),
                index,
                reason,
            })
        })
        .collect()
}

/// What every script entry has: when (s since the loop's start, or the drive's) and for whom.
pub trait Timed {
    fn t(&self) -> f64;
    fn effector(&self) -> usize;
}
