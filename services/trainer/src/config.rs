//! The trainer's settings: a TOML file (`--config`) and flags, flags winning.

use std::path::{Path, PathBuf};

use clap::Parser;
use serde::Deserialize;
use skillspring_proto::link::Endpoints;

/// Default listen endpoint when neither `--listen` nor `--connect` nor a zenoh config is given.
pub const DEFAULT_LISTEN: &str = skillspring_proto::link::DEFAULT_ENDPOINT;

#[derive(Parser, Debug, Default)]
#[command(
    name = "skillspring-trainer",
    version,
    about = "The skillspring trainer: takes demonstrations over zenoh, stores them durably, trains TP-GMM models (EM) and publishes them to reproducers.",
    after_help = "Keys and messages: proto/WIRE.md. Logs: RUST_LOG (default info). Stops cleanly on SIGINT or SIGTERM."
)]
pub struct Args {
    /// TOML file with any of the settings below (keys as the flags, with underscores).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// zenoh endpoint to connect to (repeatable), e.g. a router's.
    #[arg(long)]
    pub connect: Vec<String>,
    /// zenoh mode: peer (default) or client (with a router).
    #[arg(long)]
    pub mode: Option<String>,
    /// A zenoh configuration file (json5); multicast scouting is then as that file says.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Prefix of every key expression.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Where demos and models are stored (created if missing); default ./skillspring-data.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Largest accepted demo payload in bytes (default 16 MiB).
    #[arg(long)]
    pub max_demo_bytes: Option<usize>,
    /// Largest accepted K (default 64).
    #[arg(long)]
    pub max_components: Option<usize>,
    /// Trainings that run at once (default 1); more queue.
    #[arg(long)]
    pub max_concurrent_trainings: Option<usize>,
    /// Largest reply to a reproduce query in bytes (default 256 MiB); larger plans are refused
    /// (TooLarge) before they are computed.
    #[arg(long)]
    pub max_reproduce_bytes: Option<usize>,
    /// Largest payload on every other key, in bytes (default 16 MiB: a reproduce query may
    /// carry moving frames).
    #[arg(long)]
    pub max_request_bytes: Option<usize>,
    /// Most candidate frames per demo (default 16).
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Most samples per demo (default 100000: 100 s at 1 kHz).
    #[arg(long)]
    pub max_samples_per_demo: Option<usize>,
    /// Most demos per skill (default 1000; deleted ones do not count).
    #[arg(long)]
    pub max_demos_per_skill: Option<usize>,
    /// Most skills on this trainer (default 1000).
    #[arg(long)]
    pub max_skills: Option<usize>,
    /// Queries handled at once (default 32); beyond, a query is answered Unavailable at once.
    #[arg(long)]
    pub max_queries_in_flight: Option<usize>,
    /// Memory one training may take, in bytes (default 4 GiB): the demos projected into every
    /// frame plus EM's per-sample work, computed when a demo is added and when training starts.
    #[arg(long)]
    pub max_training_bytes: Option<usize>,
}

#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    mode: Option<String>,
    zenoh_config: Option<PathBuf>,
    prefix: Option<String>,
    data_dir: Option<PathBuf>,
    max_demo_bytes: Option<usize>,
    max_components: Option<usize>,
    max_concurrent_trainings: Option<usize>,
    max_reproduce_bytes: Option<usize>,
    max_request_bytes: Option<usize>,
    max_frames: Option<usize>,
    max_samples_per_demo: Option<usize>,
    max_demos_per_skill: Option<usize>,
    max_skills: Option<usize>,
    max_queries_in_flight: Option<usize>,
    max_training_bytes: Option<usize>,
}

/// What one sender can make the trainer hold or do; every limit refused says its name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_demo_bytes: usize,
    pub max_request_bytes: usize,
    pub max_components: usize,
    pub max_frames: usize,
    pub max_samples_per_demo: usize,
    pub max_demos_per_skill: usize,
    pub max_skills: usize,
    pub max_queries_in_flight: usize,
    pub max_training_bytes: usize,
    pub max_reproduce_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_demo_bytes: 16 << 20,
            max_request_bytes: 16 << 20,
            max_components: 64,
            max_frames: 16,
            max_samples_per_demo: 100_000,
            max_demos_per_skill: 1000,
            max_skills: 1000,
            max_queries_in_flight: 32,
            max_training_bytes: 4 << 30,
            max_reproduce_bytes: 256 << 20,
        }
    }
}

/// The settings in force.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub endpoints: Endpoints,
    pub prefix: String,
    pub data_dir: PathBuf,
    pub max_concurrent_trainings: usize,
    pub limits: Limits,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parse {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error("{0} must be at least 1")]
    Zero(&'static str),
}

impl Config {
    pub fn from_args(args: Args) -> Result<Config, ConfigError> {
        let file = match &args.config {
            Some(path) => Self::read(path)?,
            None => FileConfig::default(),
        };
        let pick = |flag: Vec<String>, file: Vec<String>| if flag.is_empty() { file } else { flag };
        let mut listen = pick(args.listen, file.listen);
        let connect = pick(args.connect, file.connect);
        let zenoh_config = args.zenoh_config.or(file.zenoh_config);
        if listen.is_empty() && connect.is_empty() && zenoh_config.is_none() {
            listen.push(DEFAULT_LISTEN.to_string());
        }
        let mut config = Config {
            endpoints: Endpoints {
                mode: Some(args.mode.or(file.mode).unwrap_or_else(|| "peer".into())),
                listen,
                connect,
                config_file: zenoh_config,
            },
            prefix: args
                .prefix
                .or(file.prefix)
                .unwrap_or_else(|| skillspring_proto::keys::DEFAULT_PREFIX.into()),
            data_dir: args
                .data_dir
                .or(file.data_dir)
                .unwrap_or_else(|| PathBuf::from("skillspring-data")),
            max_concurrent_trainings: args
                .max_concurrent_trainings
                .or(file.max_concurrent_trainings)
                .unwrap_or(1),
            limits: Limits::default(),
        };
        let l = &mut config.limits;
        // Flag, else file, else the default; none may be 0 (it would refuse everything).
        for (name, flag, from_file, value) in [
            (
                "max_demo_bytes",
                args.max_demo_bytes,
                file.max_demo_bytes,
                &mut l.max_demo_bytes,
            ),
            (
                "max_request_bytes",
                args.max_request_bytes,
                file.max_request_bytes,
                &mut l.max_request_bytes,
            ),
            (
                "max_components",
                args.max_components,
                file.max_components,
                &mut l.max_components,
            ),
            (
                "max_frames",
                args.max_frames,
                file.max_frames,
                &mut l.max_frames,
            ),
            (
                "max_samples_per_demo",
                args.max_samples_per_demo,
                file.max_samples_per_demo,
                &mut l.max_samples_per_demo,
            ),
            (
                "max_demos_per_skill",
                args.max_demos_per_skill,
                file.max_demos_per_skill,
                &mut l.max_demos_per_skill,
            ),
            (
                "max_skills",
                args.max_skills,
                file.max_skills,
                &mut l.max_skills,
            ),
            (
                "max_queries_in_flight",
                args.max_queries_in_flight,
                file.max_queries_in_flight,
                &mut l.max_queries_in_flight,
            ),
            (
                "max_training_bytes",
                args.max_training_bytes,
                file.max_training_bytes,
                &mut l.max_training_bytes,
            ),
            (
                "max_reproduce_bytes",
                args.max_reproduce_bytes,
                file.max_reproduce_bytes,
                &mut l.max_reproduce_bytes,
            ),
        ] {
            if let Some(v) = flag.or(from_file) {
                *value = v;
            }
            if *value == 0 {
                return Err(ConfigError::Zero(name));
            }
        }
        if config.max_concurrent_trainings == 0 {
            return Err(ConfigError::Zero("max_concurrent_trainings"));
        }
        Ok(config)
    }

    fn read(path: &Path) -> Result<FileConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_listen_on_loopback_and_flags_beat_the_file() {
        let c = Config::from_args(Args::default()).unwrap();
        assert_eq!(c.endpoints.listen, vec![DEFAULT_LISTEN.to_string()]);
        assert_eq!(
            (c.prefix.as_str(), c.max_concurrent_trainings),
            ("skill", 1)
        );
        let dir = std::env::temp_dir().join(format!("trainer-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.toml");
        std::fs::write(
            &path,
            "prefix = \"lab\"\nmax_components = 8\nlisten = [\"tcp/127.0.0.1:9000\"]\n",
        )
        .unwrap();
        let c = Config::from_args(Args {
            config: Some(path.clone()),
            prefix: Some("flag".into()),
            ..Args::default()
        })
        .unwrap();
        assert_eq!((c.prefix.as_str(), c.limits.max_components), ("flag", 8));
        assert_eq!(c.endpoints.listen, vec!["tcp/127.0.0.1:9000".to_string()]);
        std::fs::write(&path, "prefx = \"lab\"\n").unwrap();
        let err = Config::from_args(Args {
            config: Some(path),
            ..Args::default()
        })
        .unwrap_err()
        .to_string();
        assert!(err.contains("prefx"), "{err}");
    }
}
