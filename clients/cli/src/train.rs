//! `skill train`: on a demos file here (`offline`), or on the trainer on a skill's stored demos
//! (`remote::jobs`); which one, and which flags apply, is decided here once.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use skillspring_proto::{DemosFile, TrainingSettings};

use crate::connection::{parse_seconds, LinkArgs};
use crate::error::CliError;
use crate::remote::jobs::{Wait, DEFAULT_WAIT_TIMEOUT};
use crate::remote::{self, Action, Target};
use crate::training::TrainingArgs;

#[derive(Args)]
pub struct TrainArgs {
    /// Demonstrations (`*.demos.json`, see docs/formats.md) to train on here.
    demos: Option<PathBuf>,
    /// Train on the trainer, on the stored demonstrations of this skill.
    #[arg(long)]
    skill: Option<String>,
    /// K, the number of Gaussians.
    #[arg(long)]
    components: usize,
    #[command(flatten)]
    training: TrainingArgs,
    /// Where to write the model (`*.model.json`); with --skill, needs --wait.
    #[arg(short = 'o', long = "output")]
    output: Option<PathBuf>,
    /// Print the log-likelihood of every EM iteration to stderr (training here).
    #[arg(long)]
    verbose: bool,
    /// With --skill: follow the job until it ends (progress on stderr).
    #[arg(long)]
    wait: bool,
    /// With --wait: give up waiting after this many seconds [default: 600].
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    wait_timeout: Option<Duration>,
    #[command(flatten)]
    link: LinkArgs,
}

/// Where `skill train` trains, from its arguments.
#[derive(Debug, PartialEq)]
enum TrainPlace {
    Here { demos: PathBuf, output: PathBuf },
    Trainer { target: Target, wait: Option<Wait> },
}

impl TrainArgs {
    pub fn run(self) -> Result<(), CliError> {
        let settings = self.training.settings(self.components)?;
        let verbose = self.verbose;
        match self.place()? {
            TrainPlace::Here { demos, output } => {
                crate::offline::train_here(&demos, &settings, &output, verbose)?;
                warn_of_derivative_noise(&demos, &settings);
                Ok(())
            }
            TrainPlace::Trainer { target, wait } => {
                remote::run(&target, Action::Train { settings, wait })
            }
        }
    }

    /// Exactly one of DEMOS (here) or --skill (on the trainer), each with the flags that apply.
    fn place(self) -> Result<TrainPlace, CliError> {
        let usage = |m: &str| Err(CliError::Usage(m.to_string()));
        if self.wait_timeout.is_some() && !self.wait {
            return usage("--wait-timeout needs --wait");
        }
        match (self.demos, self.skill) {
            (None, None) => usage("train needs a demos file (`skill train DEMOS.json --components K -o MODEL.json`) or a skill on the trainer (`skill train --skill S --components K`)"),
            (Some(_), Some(_)) => usage("give either DEMOS.json (train here) or --skill S (train on the trainer), not both"),
            (Some(demos), None) => {
                let mut remote_only = self.link.given();
                if self.wait {
                    remote_only.push("--wait");
                }
                if !remote_only.is_empty() {
                    return Err(CliError::Usage(format!(
                        "{} only apply with --skill (training on the trainer)",
                        remote_only.join(", ")
                    )));
                }
                match self.output {
                    Some(output) => Ok(TrainPlace::Here { demos, output }),
                    None => usage("training on a demos file needs -o MODEL.json"),
                }
            }
            (None, Some(skill)) => {
                if self.verbose {
                    return usage("--verbose applies to training on a demos file; with --skill, --wait shows the progress");
                }
                if self.output.is_some() && !self.wait {
                    return usage("-o with --skill needs --wait (the model is written when the job is done), or fetch it later with `skill model get`");
                }
                let wait = self.wait.then(|| Wait {
                    timeout: self.wait_timeout.unwrap_or(DEFAULT_WAIT_TIMEOUT),
                    output: self.output,
                });
                Ok(TrainPlace::Trainer {
                    target: Target {
                        skill,
                        link: self.link,
                    },
                    wait,
                })
            }
        }
    }
}

/// Prints the model crate's warning when derivative noise dominates the attractor samples of
/// the demos just trained on (on the trainer, the job's message carries it). The file was read
/// and checked by the training, so it cannot fail here but by a race with an editor; then
/// there is nothing to warn about that the training did not see.
fn warn_of_derivative_noise(demos: &std::path::Path, settings: &TrainingSettings) {
    let Ok(file) = crate::io::read_json::<DemosFile>(demos) else {
        return;
    };
    if let Ok(Some(warning)) = skillspring_model::train::noise_warning(&file, settings) {
        eprintln!("{warning}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Cli, Command};
    use clap::Parser;

    /// Parses a `skill train ...` line and decides where it trains.
    fn place(args: &[&str]) -> Result<TrainPlace, String> {
        let cli = Cli::try_parse_from(["skill", "train"].iter().chain(args))
            .map_err(|e| e.to_string())?;
        match cli.command {
            Command::Train(train) => train.place().map_err(|e| e.to_string()),
            _ => unreachable!("parsed a train command"),
        }
    }

    #[test]
    fn train_here_needs_demos_and_output_and_no_remote_flags() {
        assert_eq!(
            place(&["d.json", "--components", "3", "-o", "m.json"]),
            Ok(TrainPlace::Here {
                demos: "d.json".into(),
                output: "m.json".into()
            })
        );
        let err = place(&["d.json", "--components", "3"]).unwrap_err();
        assert!(err.contains("needs -o MODEL.json"), "{err}");
        let err = place(&[
            "d.json",
            "--components",
            "3",
            "-o",
            "m.json",
            "--connect",
            "tcp/1.2.3.4:7447",
            "--wait",
        ])
        .unwrap_err();
        assert!(
            err.contains("--connect, --wait only apply with --skill"),
            "{err}"
        );
    }

    #[test]
    fn train_on_the_trainer_takes_a_skill_and_link_flags() {
        let got = place(&[
            "--skill",
            "pour",
            "--components",
            "4",
            "--connect",
            "tcp/10.0.0.1:7447",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--prefix",
            "lab",
            "--timeout",
            "2.5",
            "--wait",
            "-o",
            "m.json",
        ])
        .unwrap();
        let TrainPlace::Trainer { target, wait } = got else {
            panic!("not remote: {got:?}")
        };
        assert_eq!(target.skill, "pour");
        assert_eq!(target.link.connect.len(), 2);
        assert_eq!(target.link.prefix.as_deref(), Some("lab"));
        assert_eq!(target.link.timeout, Some(Duration::from_millis(2500)));
        assert_eq!(
            wait,
            Some(Wait {
                timeout: Duration::from_secs(600),
                output: Some("m.json".into())
            })
        );
        let TrainPlace::Trainer { wait, .. } =
            place(&["--skill", "pour", "--components", "4"]).unwrap()
        else {
            panic!()
        };
        assert_eq!(wait, None);
    }

    #[test]
    fn train_refuses_ambiguous_or_incomplete_requests() {
        for (args, expected) in [
            (&["--components", "3"][..], "train needs a demos file"),
            (
                &["d.json", "--skill", "pour", "--components", "3"][..],
                "not both",
            ),
            (
                &["--skill", "pour", "--components", "3", "-o", "m.json"][..],
                "-o with --skill needs --wait",
            ),
            (
                &["--skill", "pour", "--components", "3", "--verbose"][..],
                "--verbose applies to training on a demos file",
            ),
            (
                &[
                    "--skill",
                    "pour",
                    "--components",
                    "3",
                    "--wait-timeout",
                    "5",
                ][..],
                "--wait-timeout needs --wait",
            ),
            (
                &["--skill", "pour", "--components", "3", "--timeout", "0"][..],
                "need a number of seconds above 0",
            ),
        ] {
            let err = place(args).unwrap_err();
            assert!(err.contains(expected), "{args:?}: {err}");
        }
    }
}
