//! Reading and writing the JSON files of docs/formats.md, with errors that name the file.

use std::fs;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;

use skillspring_model::TrainedModel;
use skillspring_proto::ModelFile;
use skillspring_service::file::read_parsed;

use crate::error::{CliError, JsonError};

/// Reads and parses a JSON file.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, CliError> {
    Ok(read_parsed(path, parse_json)?)
}

/// Parses JSON text, telling a non-finite number apart from other syntax errors.
fn parse_json<T: DeserializeOwned>(text: &str) -> Result<T, JsonError> {
    serde_json::from_str(text).map_err(|source| {
        // JSON has no NaN or Infinity; say so rather than "expected value".
        let at = text
            .lines()
            .nth(source.line().saturating_sub(1))
            .and_then(|l| l.get(source.column().saturating_sub(1)..));
        let non_finite = at.is_some_and(|rest| {
            ["NaN", "Infinity", "-Infinity", "inf", "-inf"]
                .iter()
                .any(|w| rest.starts_with(w))
        });
        if non_finite || source.to_string().starts_with("number out of range") {
            JsonError::NonFinite {
                line: source.line(),
                column: source.column(),
            }
        } else {
            JsonError::Syntax(source)
        }
    })
}

/// Writes a value as JSON, through a temporary file renamed into place so that a reader never
/// sees half a file.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CliError> {
    let text = serde_json::to_string(value).map_err(|e| CliError::Write {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    })?;
    let tmp: PathBuf = {
        let mut name = path
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_default();
        name.push(".tmp");
        path.with_file_name(name)
    };
    fs::write(&tmp, text + "\n")
        .and_then(|()| fs::rename(&tmp, path))
        .map_err(|source| CliError::Write {
            path: path.to_path_buf(),
            source,
        })
}

/// Reads and checks a model file.
pub fn read_model(path: &Path) -> Result<TrainedModel, CliError> {
    let file: ModelFile = read_json(path)?;
    TrainedModel::from_file(&file).map_err(|source| CliError::Model {
        path: path.to_path_buf(),
        source,
    })
}
