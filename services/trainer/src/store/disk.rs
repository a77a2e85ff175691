//! The store's files on disk: durable writes (temporary file, fsync, rename, fsync of the
//! directory), the data directory's lock, and reading back the numbered files.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{Anomaly, StoreError};

pub(crate) fn io<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

pub(super) fn rename(from: &Path, to: &Path) -> Result<(), StoreError> {
    fs::rename(from, to).map_err(|source| StoreError::Rename {
        from: from.to_path_buf(),
        to: to.to_path_buf(),
        source,
    })
}

/// Writes a new `path` durably: temporary file, fsync, rename, fsync of the directory. On
/// failure it removes what it wrote (best effort) and says which step failed.
pub(crate) fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().expect("store paths have a parent");
    let name = path
        .file_name()
        .expect("store paths have a name")
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = File::create(&tmp)
        .map_err(io("create", &tmp))
        .and_then(|mut f| {
            f.write_all(bytes).map_err(io("write", &tmp))?;
            f.sync_all().map_err(io("fsync", &tmp))
        })
        .and_then(|()| rename(&tmp, path));
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    sync_dir(dir).inspect_err(|_| {
        let _ = fs::remove_file(path);
    })
}

pub(crate) fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io("fsync directory", dir))
}

/// Creates `dir` and its missing parents, fsyncing the parent of each one it creates, so a
/// crash cannot lose a directory whose files were fsynced.
pub(crate) fn create_dir_durably(dir: &Path) -> Result<(), StoreError> {
    let mut missing = Vec::new();
    let mut next = Some(dir);
    while let Some(d) = next.filter(|d| !d.as_os_str().is_empty() && !d.is_dir()) {
        missing.push(d);
        next = d.parent();
    }
    for d in missing.into_iter().rev() {
        match fs::create_dir(d) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && d.is_dir() => continue,
            Err(e) => return Err(io("create directory", d)(e)),
        }
        let parent = d.parent().filter(|p| !p.as_os_str().is_empty());
        sync_dir(parent.unwrap_or(Path::new(".")))?;
    }
    Ok(())
}

/// Takes `DATA/lock` for this process (non-blocking) and writes the pid into it.
pub(super) fn lock_data_dir(root: &Path) -> Result<File, StoreError> {
    let path = root.join("lock");
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io("open", &path))?;
    // SAFETY: flock only takes a file descriptor, which `file` keeps open during the call.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
            return Err(io("lock", &path)(e));
        }
        // The holder may not have written its pid yet: then it is unknown.
        let mut text = String::new();
        let pid = file
            .read_to_string(&mut text)
            .ok()
            .and_then(|_| text.trim().parse().ok());
        return Err(StoreError::Locked { path, pid });
    }
    // Overwritten in place, then cut: no new block is needed, even on a full disk.
    let pid = format!("{}\n", std::process::id());
    file.write_all_at(pid.as_bytes(), 0)
        .and_then(|()| file.set_len(pid.len() as u64))
        .map_err(io("write the pid into", &path))?;
    Ok(file)
}

/// `<id>.<rest>` -> (id, rest), for the numbered files of `demos/` and `models/`.
pub(crate) fn numbered(name: &str) -> Option<(u64, &str)> {
    let (digits, rest) = name.split_once('.')?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((digits.parse().ok()?, rest))
}

/// `Ok(Err(reason))` when the file was read but does not parse.
pub(crate) fn read_json<T: for<'de> Deserialize<'de>>(
    path: &Path,
) -> Result<Result<T, String>, StoreError> {
    let bytes = fs::read(path).map_err(io("read", path))?;
    Ok(serde_json::from_slice(&bytes).map_err(|e| e.to_string()))
}

pub(super) fn read_request_id(path: &Path) -> Result<Result<u64, String>, StoreError> {
    let bytes = fs::read(path).map_err(io("read", path))?;
    Ok(std::str::from_utf8(&bytes)
        .ok()
        .and_then(|t| t.trim().parse::<u64>().ok())
        .filter(|&r| r != 0)
        .ok_or_else(|| "not a request id (a positive integer)".to_string()))
}

pub(super) fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(suffix);
    PathBuf::from(name)
}

pub(crate) fn quarantine(
    path: &Path,
    reason: String,
    anomalies: &mut Vec<Anomaly>,
) -> Result<(), StoreError> {
    let set_aside = with_suffix(path, ".corrupt");
    rename(path, &set_aside)?;
    anomalies.push(Anomaly::Corrupt {
        path: path.to_path_buf(),
        reason,
        set_aside,
    });
    Ok(())
}

/// The entries of `dir` by name (none when it does not exist); `.tmp` files are removed and
/// reported.
pub(crate) fn list_dir(
    dir: &Path,
    anomalies: &mut Vec<Anomaly>,
) -> Result<Vec<String>, StoreError> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut names = Vec::new();
    for entry in fs::read_dir(dir).map_err(io("read directory", dir))? {
        let entry = entry.map_err(io("read directory", dir))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name.ends_with(".tmp") {
            let path = entry.path();
            fs::remove_file(&path).map_err(io("remove", &path))?;
            anomalies.push(Anomaly::PartialWrite(path));
        } else {
            names.push(name);
        }
    }
    Ok(names)
}

/// Whether anything is at `path` (a file that a failed add could not remove).
pub(super) fn exists(path: &Path) -> bool {
    fs::symlink_metadata(path).is_ok()
}
