//! The trainer's settings: a TOML file (`--config`) and flags, flags winning.

use std::path::PathBuf;

use clap::Parser;
use serde::Deserialize;
use skillspring_proto::link::Endpoints;
use skillspring_service::file::{read_parsed, FileError};
use skillspring_service::{Role, ZenohArgs};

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
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Where demos and models are stored (created if missing); default ./skillspring-data.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// How long a deleted demo stays in the trash, restorable (`skill demo restore`), in
    /// seconds (default 604800: 7 days); 0 purges a deleted demo at once.
    #[arg(long)]
    pub trash_seconds: Option<u64>,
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
    trash_seconds: Option<u64>,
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

/// How long a deleted demo stays restorable by default: 7 days.
pub const DEFAULT_TRASH_SECONDS: u64 = 7 * 24 * 3600;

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
    /// How long a deleted demo stays restorable, in seconds.
    pub trash_seconds: u64,
    pub max_concurrent_trainings: usize,
    pub limits: Limits,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The `--config` file could not be read or parsed: its path, then the io or TOML error,
    /// worded as the trainer always has (without the CLI's "cannot read:").
    #[error("{}: {}", .0.path().display(), .0.reason())]
    File(#[from] FileError<toml::de::Error>),
    #[error("{0} must be at least 1")]
    Zero(&'static str),
}

/// A training that would take more memory than `max_training_bytes` allows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("training skill `{skill}` on {samples} samples in {frames} frames with K = {components} would take about {bytes} bytes, over the limit of {limit} bytes (max_training_bytes)")]
pub struct TrainingTooLarge {
    pub skill: String,
    pub samples: usize,
    pub frames: usize,
    pub components: usize,
    pub bytes: usize,
    pub limit: usize,
}

impl Limits {
    /// The memory a training of `samples` samples of dimension `dim` (V = D + U) in `frames`
    /// frames would take with `components`; refused when a demo would make it too large
    /// (checked before the demo is stored) and when a training starts.
    pub fn check_training(
        &self,
        skill: &str,
        samples: usize,
        frames: usize,
        dim: usize,
        components: usize,
    ) -> Result<(), TrainingTooLarge> {
        let bytes = skillspring_model::train::training_bytes(samples, frames, dim, components)
            .unwrap_or(usize::MAX);
        if bytes > self.max_training_bytes {
            return Err(TrainingTooLarge {
                skill: skill.to_string(),
                samples,
                frames,
                components,
                bytes,
                limit: self.max_training_bytes,
            });
        }
        Ok(())
    }

    /// Each limit: the flag, else the file, else the default; none may be 0 (it would refuse
    /// everything).
    fn from_settings(args: &Args, file: &FileConfig) -> Result<Limits, ConfigError> {
        let d = Limits::default();
        let pick = |name, flag: Option<usize>, from_file: Option<usize>, default| match flag
            .or(from_file)
            .unwrap_or(default)
        {
            0 => Err(ConfigError::Zero(name)),
            v => Ok(v),
        };
        macro_rules! limit {
            ($name:ident) => {
                pick(stringify!($name), args.$name, file.$name, d.$name)?
            };
        }
        Ok(Limits {
            max_demo_bytes: limit!(max_demo_bytes),
            max_request_bytes: limit!(max_request_bytes),
            max_components: limit!(max_components),
            max_frames: limit!(max_frames),
            max_samples_per_demo: limit!(max_samples_per_demo),
            max_demos_per_skill: limit!(max_demos_per_skill),
            max_skills: limit!(max_skills),
            max_queries_in_flight: limit!(max_queries_in_flight),
            max_training_bytes: limit!(max_training_bytes),
            max_reproduce_bytes: limit!(max_reproduce_bytes),
        })
    }
}

impl Config {
    pub fn from_args(args: Args) -> Result<Config, ConfigError> {
        let file = match &args.config {
            Some(path) => read_parsed(path, |text| toml::from_str(text))?,
            None => FileConfig::default(),
        };
        let zenoh = args.zenoh.clone().or(ZenohArgs {
            connect: file.connect.clone(),
            listen: file.listen.clone(),
            mode: file.mode.clone(),
            zenoh_config: file.zenoh_config.clone(),
            prefix: file.prefix.clone(),
        });
        let config = Config {
            endpoints: zenoh.endpoints(Role::Hub),
            prefix: zenoh.prefix().to_string(),
            data_dir: args
                .data_dir
                .clone()
                .or(file.data_dir.clone())
                .unwrap_or_else(|| PathBuf::from("skillspring-data")),
            trash_seconds: args
                .trash_seconds
                .or(file.trash_seconds)
                .unwrap_or(DEFAULT_TRASH_SECONDS),
            max_concurrent_trainings: args
                .max_concurrent_trainings
                .or(file.max_concurrent_trainings)
                .unwrap_or(1),
            limits: Limits::from_settings(&args, &file)?,
        };
        if config.max_concurrent_trainings == 0 {
            return Err(ConfigError::Zero("max_concurrent_trainings"));
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_listen_on_loopback_and_flags_beat_the_file() {
        let c = Config::from_args(Args::default()).unwrap();
        assert_eq!(
            c.endpoints.listen,
            vec![skillspring_proto::keys::DEFAULT_ENDPOINT.to_string()]
        );
        assert_eq!(
            (c.prefix.as_str(), c.max_concurrent_trainings),
            ("skill", 1)
        );
        assert_eq!(c.trash_seconds, 604_800, "a week");
        let dir = std::env::temp_dir().join(format!("trainer-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.toml");
        std::fs::write(
            &path,
            "prefix = \"lab\"\nmax_components = 8\ntrash_seconds = 60\nlisten = [\"tcp/127.0.0.1:9000\"]\n",
        )
        .unwrap();
        let c = Config::from_args(Args {
            config: Some(path.clone()),
            zenoh: ZenohArgs {
                prefix: Some("flag".into()),
                ..ZenohArgs::default()
            },
            ..Args::default()
        })
        .unwrap();
        assert_eq!((c.prefix.as_str(), c.limits.max_components), ("flag", 8));
        assert_eq!(c.trash_seconds, 60);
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

    #[test]
    fn an_unreadable_config_names_the_path_then_the_io_error() {
        let path = std::env::temp_dir().join(format!(
            "trainer-config-missing-{}.toml",
            std::process::id()
        ));
        let io = std::fs::read_to_string(&path).unwrap_err();
        let err = Config::from_args(Args {
            config: Some(path.clone()),
            ..Args::default()
        })
        .unwrap_err()
        .to_string();
        assert_eq!(err, format!("{}: {io}", path.display()));
    }
}
