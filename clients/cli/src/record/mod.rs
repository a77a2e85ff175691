//! `skill record`: the front end of `skillspring_ingest`'s [`Recorder`] (one demonstration
//! from live pose sources). Here: the flags checked, the end of the recording (--seconds,
//! Enter or Ctrl-C), one live line per source every second, and the demo written (appended
//! with `--append`) and sent to the trainer with `--to-trainer`.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use skillspring_ingest::record::{
    RecordConfig, RecordError, RecordedDemo, Recorder, TrackStatus, MAX_SECONDS,
};
use skillspring_ingest::sources::PoseSource;
use skillspring_proto::files::{Demo, DemosFile};
use skillspring_proto::keys::check_name;
use skillspring_proto::wire::unix_ns;

use crate::connection::LinkArgs;
use crate::error::CliError;
use crate::io::{read_json, write_json};
use crate::remote::{self, demos::uploads, Action, RemoteError, Target};

/// Record one demonstration from live pose sources.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Where the demonstrated hand is: stream:NAME, ros2:/TOPIC[#CHILD], robot:ROBOT/N or
    /// fixed:X,Y,Z[,QX,QY,QZ,QW].
    #[arg(long, value_name = "SOURCE")]
    hand: PoseSource,
    /// A candidate frame and its source (repeatable, in the demo's frame order), e.g.
    /// `goal=stream:box`, `torso=fixed:0,0,0.4`.
    #[arg(long = "frame", value_name = "NAME=SOURCE")]
    frames: Vec<String>,
    /// For task-variable skills: the source whose position is the input.
    #[arg(long, value_name = "SOURCE")]
    input: Option<PoseSource>,
    /// How long to record (s, at most 600); without it, until Enter (in a terminal) or Ctrl-C.
    #[arg(long)]
    seconds: Option<f64>,
    /// The demo's sampling rate (Hz): every source is interpolated onto this clock.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Longest time between two samples of a source that is interpolated over (ms); a longer
    /// gap refuses the recording.
    #[arg(long, default_value_t = 100.0)]
    max_gap_ms: f64,
    /// Smooth the hand's positions and derive its velocities and accelerations by a local
    /// polynomial fit over S seconds (written as x, dx, ddx); off by default (the trainer
    /// derives them by forward differences, as pbdlib).
    #[arg(long, value_name = "S")]
    smooth: Option<f64>,
    /// The demos file to write (a new file with this one demo, or see --append).
    #[arg(short = 'o', long = "output", value_name = "DEMOS.json")]
    output: PathBuf,
    /// Add the demo to an existing demos file (same frames and rate) instead of replacing it.
    #[arg(long)]
    append: bool,
    /// Log every received sample as it arrived to this MCAP file (`skill replay` sends it again).
    #[arg(long, value_name = "RAW.mcap")]
    mcap: Option<PathBuf>,
    /// The skill, for --to-trainer.
    #[arg(long)]
    skill: Option<String>,
    /// Also add the demo to --skill on the trainer.
    #[arg(long, requires = "skill")]
    to_trainer: bool,
    /// The ROS 2 domain of ros2: sources.
    #[arg(long, default_value_t = 0)]
    ros_domain: u32,
    #[command(flatten)]
    link: LinkArgs,
}

impl RecordArgs {
    pub fn run(self) -> Result<(), CliError> {
        let plan = self.plan()?;
        let runtime = skillspring_service::runtime(2).map_err(RemoteError::Runtime)?;
        let recorded = runtime.block_on(self.record(&plan.recorder))?;
        drop(runtime);
        let demo = self.finish(recorded)?;
        self.write(&plan, demo)
    }

    /// The flags checked, and the recorder.
    fn plan(&self) -> Result<Plan, CliError> {
        self.check_numbers()?;
        let usage = |m: String| CliError::Usage(m);
        if let Some(skill) = &self.skill {
            check_name("skill", skill).map_err(|e| usage(e.to_string()))?;
        }
        let keys = skillspring_proto::keys::Keys::new(self.link.prefix())
            .map_err(|e| usage(e.to_string()))?;
        let mut frames: Vec<(String, PoseSource)> = Vec::new();
        for f in &self.frames {
            let (name, source) = f
                .split_once('=')
                .ok_or_else(|| usage(format!("--frame {f}: expected NAME=SOURCE")))?;
            check_name("frame", name).map_err(|e| usage(format!("--frame {f}: {e}")))?;
            if frames.iter().any(|(n, _)| n == name) {
                return Err(usage(format!("--frame {name} is given twice")));
            }
            let source: PoseSource = source
                .parse()
                .map_err(|e| usage(format!("--frame {f}: {e}")))?;
            frames.push((name.to_string(), source));
        }
        let recorder = Recorder::new(RecordConfig {
            hand: self.hand.clone(),
            frames,
            input: self.input.clone(),
            rate: self.rate,
            max_gap_ms: self.max_gap_ms,
            smooth: self.smooth,
            keys,
            ros_domain: self.ros_domain,
            mcap: self.mcap.clone(),
        })
        .map_err(|e| usage(e.to_string()))?;
        let existing = self.existing(recorder.frame_names())?;
        Ok(Plan { recorder, existing })
    }

    /// --rate, --max-gap-ms, --seconds and --smooth in range.
    fn check_numbers(&self) -> Result<(), CliError> {
        let usage = |m: String| Err(CliError::Usage(m));
        if !(self.rate.is_finite() && (1.0..=1000.0).contains(&self.rate)) {
            return usage(format!("--rate must be 1..=1000 Hz, got {}", self.rate));
        }
        if !(self.max_gap_ms.is_finite() && self.max_gap_ms > 0.0) {
            return usage(format!(
                "--max-gap-ms must be positive, got {}",
                self.max_gap_ms
            ));
        }
        match self.seconds {
            Some(s) if !(s.is_finite() && s > 0.0 && s <= MAX_SECONDS) => {
                return usage(format!("--seconds must be in (0, {MAX_SECONDS}], got {s}"))
            }
            None if !std::io::stdin().is_terminal() => {
                return usage(
                    "give --seconds (stdin is not a terminal, so Enter cannot end the recording)"
                        .into(),
                )
            }
            _ => {}
        }
        if let Some(s) = self.smooth {
            if !(s.is_finite() && s > 0.0) {
                return usage(format!(
                    "--smooth must be a positive number of seconds, got {s}"
                ));
            }
        }
        Ok(())
    }

    /// The demos file appended to (--append, if it exists), checked against the frames and rate.
    fn existing(&self, frame_names: &[String]) -> Result<Option<DemosFile>, CliError> {
        if !(self.append && self.output.exists()) {
            return Ok(None);
        }
        let file: DemosFile = read_json(&self.output)?;
        let dt = 1.0 / self.rate;
        if file.frames != frame_names || (file.dt - dt).abs() > 1e-12 * dt.max(1.0) {
            return Err(CliError::Usage(format!(
                "{}: --append needs the same frames ({:?}) and rate ({} Hz) as the file, which has {:?} at {} Hz",
                self.output.display(),
                frame_names,
                self.rate,
                file.frames,
                1.0 / file.dt
            )));
        }
        Ok(Some(file))
    }

    /// Records until --seconds, Enter or Ctrl-C, one live line per source every second.
    async fn record(&self, recorder: &Recorder) -> Result<skillspring_ingest::Recording, CliError> {
        let mut shutdown = skillspring_service::Shutdown::new();
        let session = self.link.open_streaming().await?;
        let enter = Arc::new(tokio::sync::Notify::new());
        if self.seconds.is_none() {
            let e = Arc::clone(&enter);
            // A plain thread: stdin blocks, and the runtime must not wait for it at exit.
            std::thread::spawn(move || {
                let mut line = String::new();
                let _ = std::io::stdin().read_line(&mut line);
                e.notify_one();
            });
        }
        // First polled once every source is subscribed: the clock starts there.
        let stop = async {
            let how = match self.seconds {
                Some(s) => format!("for {s} s"),
                None => "until Enter (or Ctrl-C)".to_string(),
            };
            eprintln!(
                "recording {} source(s) {how} at {} Hz into {}",
                recorder.subscribed(),
                self.rate,
                self.output.display()
            );
            let started = Instant::now();
            let limit = Duration::from_secs_f64(self.seconds.unwrap_or(MAX_SECONDS));
            let why = tokio::select! {
                _ = tokio::time::sleep_until((started + limit).into()) => "done",
                _ = shutdown.signalled() => "interrupted (the demo is kept)",
                _ = enter.notified() => "stopped",
            };
            (why, started)
        };
        let result = recorder.run(&session, stop, live_lines).await;
        let _ = session.close().await;
        let ((why, started), recording) = result.map_err(record_error)?;
        eprintln!(
            "recording {why} after {:.1} s",
            started.elapsed().as_secs_f64()
        );
        if let Some(path) = recorder.mcap() {
            eprintln!("every received sample is logged in {}", path.display());
        }
        Ok(recording)
    }

    /// The recording on one clock, as a demo.
    fn finish(&self, recording: skillspring_ingest::Recording) -> Result<Demo, CliError> {
        for t in recording.summaries() {
            if let Some(why) = &t.last_refusal {
                eprintln!(
                    "{}: {} samples refused, the last: {why}",
                    t.label, t.refused
                );
            }
            if t.overflowed {
                eprintln!(
                    "{}: more than {} samples: the rest was not kept",
                    t.label,
                    skillspring_ingest::record::MAX_SAMPLES
                );
            }
        }
        let RecordedDemo { demo, ticks } = recording.demo().map_err(record_error)?;
        eprintln!(
            "one demo of {} samples ({:.2} s at {} Hz)",
            ticks,
            ticks as f64 / self.rate,
            self.rate
        );
        Ok(demo)
    }
    /// Writes (or appends) the demo, then sends it to the trainer if asked.
    fn write(&self, plan: &Plan, demo: Demo) -> Result<(), CliError> {
        let mut file = plan.existing.clone().unwrap_or_else(|| DemosFile {
            dt: 1.0 / self.rate,
            frames: plan.recorder.frame_names().to_vec(),
            demos: Vec::new(),
        });
        file.demos.push(demo.clone());
        write_json(&self.output, &file)?;
        eprintln!("{}: {} demo(s)", self.output.display(), file.demos.len());
        if self.to_trainer {
            let skill = self
                .skill
                .clone()
                .expect("clap requires --skill with --to-trainer");
            let one = DemosFile {
                demos: vec![demo],
                ..file
            };
            let uploads = uploads(&one).map_err(|(index, source)| RemoteError::DemoShape {
                path: self.output.clone(),
                index,
                source,
            })?;
            remote::run(
                &Target {
                    skill,
                    link: self.link.clone(),
                },
                Action::DemoAdd {
                    path: self.output.clone(),
                    uploads,
                },
            )?;
        }
        Ok(())
    }
}

/// What `plan` made: the recorder, the file appended to.
struct Plan {
    recorder: Recorder,
    existing: Option<DemosFile>,
}

/// A recorder's error as the CLI says it (the flags' names where a flag is at fault).
fn record_error(e: RecordError) -> CliError {
    match e {
        RecordError::Smooth { window_s, source } => {
            CliError::Usage(format!("--smooth {window_s}: {source}"))
        }
        RecordError::McapLog(e) => CliError::McapLog(e),
        e => CliError::Usage(e.to_string()),
    }
}

/// Every second, one line per source: the rate seen, the age of its newest pose, its gaps.
fn live_lines(tracks: &[TrackStatus]) {
    let now = unix_ns();
    for t in tracks {
        let age = match t.newest_ns {
            Some(c) if now >= c => format!("{:.0} ms", (now - c) as f64 / 1e6),
            Some(_) => "ahead of this clock".to_string(),
            None => "no pose yet".to_string(),
        };
        eprintln!(
            "  {:<16} {:>6} Hz  age {age:<10} gaps {}  refused {}  ({})",
            t.label, t.window, t.gaps, t.refused, t.source
        );
    }
}
