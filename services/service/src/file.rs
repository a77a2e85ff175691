//! A file a user named (a settings file, a demos or model file) that could not be read or
//! parsed: one error for the services and the CLI, whose message starts with the path so that
//! the user knows which of their files to fix.

use std::fmt::Display;
use std::path::{Path, PathBuf};

/// A file that could not be read, or whose text its format refused (`E`: the parser's error).
#[derive(Debug, thiserror::Error)]
pub enum FileError<E> {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parse { path: PathBuf, source: E },
}

impl<E> FileError<E> {
    /// The file concerned.
    pub fn path(&self) -> &Path {
        match self {
            FileError::Read { path, .. } | FileError::Parse { path, .. } => path,
        }
    }
}

impl<E: Display> FileError<E> {
    /// Why, without the path: the io error or the parser's.
    pub fn reason(&self) -> &dyn Display {
        match self {
            FileError::Read { source, .. } => source,
            FileError::Parse { source, .. } => source,
        }
    }
}

/// Reads the file at `path` as UTF-8 text and parses it with `parse`.
pub fn read_parsed<T, E>(
    path: &Path,
    parse: impl FnOnce(&str) -> Result<T, E>,
) -> Result<T, FileError<E>> {
    let text = std::fs::read_to_string(path).map_err(|source| FileError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text).map_err(|source| FileError::Parse {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_file() {
        let dir = std::env::temp_dir().join(format!("service-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.txt");
        let err = read_parsed(&missing, |t| Ok::<_, std::num::ParseIntError>(t.len())).unwrap_err();
        assert!(matches!(err, FileError::Read { .. }));
        assert!(
            err.to_string()
                .starts_with(&format!("{}: cannot read: ", missing.display())),
            "{err}"
        );
        let bad = dir.join("bad.txt");
        std::fs::write(&bad, "x").unwrap();
        let err = read_parsed(&bad, str::parse::<u32>).unwrap_err();
        assert_eq!(err.path(), bad.as_path());
        assert_eq!(
            err.to_string(),
            format!("{}: invalid digit found in string", bad.display())
        );
        assert_eq!(err.reason().to_string(), "invalid digit found in string");
        std::fs::write(&bad, "42").unwrap();
        assert_eq!(read_parsed(&bad, str::parse::<u32>).unwrap(), 42);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
