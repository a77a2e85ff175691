//! What the workspace's tests share, in one place: free loopback ports, fresh temp dirs, the
//! built binaries as processes (SIGTERM, SIGKILL on drop), float comparisons and the pbdlib
//! reference data. The rigs that need zenoh or iceoryx2 are behind features, so that a crate
//! whose tests need neither builds neither.

pub mod messages;
pub mod models;
pub mod process;

#[cfg(feature = "fuzz")]
pub mod fuzz;
#[cfg(feature = "fuzz")]
pub mod live;
#[cfg(feature = "zenoh")]
pub mod session;
#[cfg(feature = "shm")]
pub mod shm;
#[cfg(feature = "zenoh")]
pub mod trainer;

pub use process::{
    assert_success, binary, make_certs, make_certs_run, remote_train_args, reproduce_args,
    robot_args, sigterm, skill, skill_ok, spawn_joint_sim, synth_reaches, terminate, wait_output,
    Process,
};

use std::borrow::Borrow;
use std::net::TcpListener;
use std::path::PathBuf;

use serde_json::Value;

/// A loopback port nothing listens on right now.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A fresh directory under the system temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "skillspring-it-{}-{name}-{}",
        std::process::id(),
        free_port()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temp dir");
    dir
}

/// A file `file_name` holding `contents`, in a fresh [`temp_dir`] named `name`.
pub fn temp_file(name: &str, file_name: &str, contents: &str) -> PathBuf {
    let path = temp_dir(name).join(file_name);
    std::fs::write(&path, contents).expect("a temp file");
    path
}

/// Owned copies of `args`, for [`Process::spawn`].
pub fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|a| a.to_string()).collect()
}

/// The Euclidean distance between `a` and `b`.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The value of `name=N` in a reproducer's last "stopped" log line (its exit's counts).
pub fn logged_count(log: &str, name: &str) -> Option<u64> {
    let line = log.lines().rev().find(|l| l.contains("stopped"))?;
    let rest = &line[line.find(&format!("{name}="))? + name.len() + 1..];
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// The numbers of a JSON value, nested arrays flattened in order (panics on anything else).
pub fn floats(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        other => panic!("not a number: {other}"),
    }
}

/// The largest `|a_i - b_i|`; `a` and `b` must be as long as each other.
pub fn max_abs_diff<A: Borrow<f64>, B: Borrow<f64>>(
    a: impl IntoIterator<Item = A>,
    b: impl IntoIterator<Item = B>,
) -> f64 {
    let a: Vec<f64> = a.into_iter().map(|x| *x.borrow()).collect();
    let b: Vec<f64> = b.into_iter().map(|x| *x.borrow()).collect();
    assert_eq!(a.len(), b.len(), "compared vectors of different lengths");
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The one rule for a test whose prerequisite is missing: under `CI=true` (where the test
/// command installs everything it can) a failure with `reason`, elsewhere "skipped: reason"
/// printed and the test passes. Call it, then return.
pub fn skip_or_fail(reason: &str) {
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "a prerequisite is missing under CI=true: {reason}"
    );
    println!("skipped: {reason}");
}

/// The pbdlib reference data beside the project (`../shared/data/pbdlib`, GPLv3, read in
/// place, never copied), if present; when absent, [`skip_or_fail`] says where it looked.
pub fn pbdlib_dir() -> Option<PathBuf> {
    pbdlib_dir_with(&["lqr01.demos.json", "lqr01.expected.json"])
}

/// [`pbdlib_dir`] when it holds `files`.
pub fn pbdlib_dir_with(files: &[&str]) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/pbdlib");
    let present = files.iter().all(|f| dir.join(f).exists());
    if !present {
        skip_or_fail(&format!(
            "pbdlib reference data not found at {} (it lives in ../shared/data/pbdlib beside the project)",
            dir.display()
        ));
    }
    present.then_some(dir)
}

/// `proto/golden`: the golden messages, the wire's one source of truth.
pub fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../proto/golden")
}
