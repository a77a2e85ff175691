//! `skill record`: the front end of `skillspring_ingest`'s [`Recorder`] (one demonstration
//! from live pose sources). Here: the flags checked, the end of the recording (--seconds,
//! Enter or Ctrl-C), one live line per source every second on stderr, and the demo written
//! (appended with `--append`), sent to the trainer with `--to-trainer`, or printed as one JSON
//! object with `--json` ([`json`]).

mod json;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use skillspring_ingest::record::{
    RecordConfig, RecordedDemo, Recorder, Roles, Sampling, TrackStatus, MAX_SECONDS,
};
use skillspring_ingest::sources::PoseSource;
use skillspring_proto::files::{Demo, DemosFile};
use skillspring_proto::keys::check_name;
use skillspring_proto::wire::unix_ns;

use crate::connection::LinkArgs;
use crate::error::CliError;
use crate::io::{read_json, write_json};
use crate::remote::{self, demos::uploads, Action, RemoteError, Target};
use json::{Failure, Kind, Report, Stop};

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
    /// Also record the hand's orientation from its poses (a PoseStamped's, a FramePose's A),
    /// resampled by slerp onto the demo's clock, as the demo's `q` (unit quaternions x y z w).
    /// With --append, the file's demos must carry it too (a skill's demos have it all or none).
    #[arg(long)]
    orientation: bool,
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
    /// The demos file to write (a new file with this one demo, or see --append); optional
    /// with --json.
    #[arg(
        short = 'o',
        long = "output",
        value_name = "DEMOS.json",
        required_unless_present = "json"
    )]
    output: Option<PathBuf>,
    /// Add the demo to an existing demos file (same frames and rate) instead of replacing it.
    #[arg(long, requires = "output")]
    append: bool,
    /// Print the recording as one JSON object on stdout when it ends (the demo, dt, frames,
    /// ticks, how it stopped, each source's samples received and refused; on failure an
    /// `error` object {error, kind} and exit code 2; docs/recording.md). The live lines stay
    /// on stderr.
    #[arg(long)]
    json: bool,
    /// Log every received sample as it arrived to this MCAP file (`skill replay` sends it again).
    #[arg(long, value_name = "RAW.mcap")]
    mcap: Option<PathBuf>,
    /// The skill, for --to-trainer.
    #[arg(long)]
    skill: Option<String>,
    /// Also add the demo to --skill on the trainer (not with --json: stdout is the JSON's).
    #[arg(long, requires = "skill", conflicts_with = "json")]
    to_trainer: bool,
    /// The ROS 2 domain of ros2: sources.
    #[arg(long, default_value_t = 0)]
    ros_domain: u32,
    #[command(flatten)]
    link: LinkArgs,
}

impl RecordArgs {
    pub fn run(self) -> Result<(), CliError> {
        let mut report = Report {
            dt: 1.0 / self.rate,
            ..Report::default()
        };
        let result = self.record_into(&mut report);
        if self.json {
            report.error = result.as_ref().err().map(Failure::report);
            let text = serde_json::to_string(&report)
                .map_err(|e| CliError::Usage(format!("the recording does not make JSON: {e}")))?;
            println!("{text}");
        }
        result.map_err(|f| *f.error)
    }

    /// The recording, from the flags to the demo written, into `report` as far as it went.
    fn record_into(&self, report: &mut Report) -> Result<(), Failure> {
        let plan = self.plan()?;
        report.frames = plan.recorder.frame_names().to_vec();
        report.mcap = plan.recorder.mcap().map(PathBuf::from);
        let runtime = skillspring_service::runtime(2)
            .map_err(|e| Failure::new(Kind::Connection, RemoteError::Runtime(e)))?;
        let (stopped, seconds, recording) = runtime.block_on(self.record(&plan.recorder))?;
        drop(runtime);
        (report.stopped, report.seconds) = (Some(stopped), Some(seconds));
        report.tracks = recording.summaries();
        let recorded = self.finish(recording)?;
        report.orientation = recorded.demo.q.is_some();
        if let Some(output) = &self.output {
            self.write(output, &plan, &recorded.demo)?;
            report.output = Some(output.clone());
        }
        report.recorded = Some(recorded);
        Ok(())
    }

    /// The flags checked, and the recorder (which checks --rate, --max-gap-ms and --smooth).
    fn plan(&self) -> Result<Plan, Failure> {
        self.check_seconds()?;
        let usage = |m: String| Failure::usage(m);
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
            let source: PoseSource = source
                .parse()
                .map_err(|e| usage(format!("--frame {f}: {e}")))?;
            frames.push((name.to_string(), source));
        }
        let recorder = Recorder::new(RecordConfig {
            roles: Roles {
                hand: self.hand.clone(),
                frames,
                input: self.input.clone(),
            },
            sampling: Sampling {
                rate: self.rate,
                max_gap_ms: self.max_gap_ms,
                smooth: self.smooth,
            },
            keys,
            ros_domain: self.ros_domain,
            mcap: self.mcap.clone(),
            orientation: self.orientation,
        })
        .map_err(Failure::record)?;
        let existing = self.existing(recorder.frame_names()).map_err(|e| match e {
            CliError::Usage(m) => Failure::usage(m),
            e => Failure::new(Kind::File, e),
        })?;
        Ok(Plan { recorder, existing })
    }

    /// --seconds in range, or given where Enter cannot end the recording.
    fn check_seconds(&self) -> Result<(), Failure> {
        match self.seconds {
            Some(s) if !(s.is_finite() && s > 0.0 && s <= MAX_SECONDS) => Err(Failure::usage(
                format!("--seconds must be in (0, {MAX_SECONDS}], got {s}"),
            )),
            None if !std::io::stdin().is_terminal() => Err(Failure::usage(
                "give --seconds (stdin is not a terminal, so Enter cannot end the recording)"
                    .into(),
            )),
            _ => Ok(()),
        }
    }

    /// The demos file appended to (--append, if it exists), checked against the frames and rate.
    fn existing(&self, frame_names: &[String]) -> Result<Option<DemosFile>, CliError> {
        let Some(output) = self.output.as_ref().filter(|o| self.append && o.exists()) else {
            return Ok(None);
        };
        let file: DemosFile = read_json(output)?;
        let oriented = |d: &Demo| d.q.is_some();
        if let Some(d) = file.demos.iter().find(|d| oriented(d) != self.orientation) {
            let (has, flag) = match oriented(d) {
                true => ("carry the hand's orientation (q)", "give --orientation"),
                false => ("carry no orientation (q)", "leave out --orientation"),
            };
            return Err(CliError::Usage(format!(
                "{}: its demos {has}, and a skill's demos have it all or none: {flag}",
                output.display()
            )));
        }
        let dt = 1.0 / self.rate;
        if file.frames != frame_names || (file.dt - dt).abs() > 1e-12 * dt.max(1.0) {
            return Err(CliError::Usage(format!(
                "{}: --append needs the same frames ({:?}) and rate ({} Hz) as the file, which has {:?} at {} Hz",
                output.display(),
                frame_names,
                self.rate,
                file.frames,
                1.0 / file.dt
            )));
        }
        Ok(Some(file))
    }

    /// Records until --seconds, Enter or Ctrl-C, one live line per source every second: how
    /// it stopped, after how many seconds, and what arrived.
    async fn record(
        &self,
        recorder: &Recorder,
    ) -> Result<(Stop, f64, skillspring_ingest::Recording), Failure> {
        let mut shutdown = skillspring_service::Shutdown::new();
        let session = self
            .link
            .open_streaming()
            .await
            .map_err(|e| Failure::new(Kind::Connection, e))?;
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
            let into = match &self.output {
                Some(o) => o.display().to_string(),
                None => "the JSON on stdout".to_string(),
            };
            eprintln!(
                "recording {} source(s) {how} at {} Hz into {into}",
                recorder.subscribed(),
                self.rate,
            );
            let started = Instant::now();
            let limit = Duration::from_secs_f64(self.seconds.unwrap_or(MAX_SECONDS));
            let why = tokio::select! {
                _ = tokio::time::sleep_until((started + limit).into()) => Stop::Seconds,
                _ = shutdown.signalled() => Stop::Signal,
                _ = enter.notified() => Stop::Enter,
            };
            (why, started)
        };
        let result = recorder.run(&session, stop, live_lines).await;
        let _ = session.close().await;
        let ((why, started), recording) = result.map_err(Failure::record)?;
        let seconds = started.elapsed().as_secs_f64();
        eprintln!("recording {} after {seconds:.1} s", why.said());
        if let Some(path) = recorder.mcap() {
            eprintln!("every received sample is logged in {}", path.display());
        }
        Ok((why, seconds, recording))
    }

    /// The recording on one clock, as a demo.
    fn finish(&self, recording: skillspring_ingest::Recording) -> Result<RecordedDemo, Failure> {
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
        let recorded = recording.demo().map_err(Failure::record)?;
        eprintln!(
            "one demo of {} samples ({:.2} s at {} Hz)",
            recorded.ticks,
            recorded.ticks as f64 / self.rate,
            self.rate
        );
        Ok(recorded)
    }

    /// Writes (or appends) the demo to `output`, then sends it to the trainer if asked.
    fn write(&self, output: &std::path::Path, plan: &Plan, demo: &Demo) -> Result<(), Failure> {
        let mut file = plan.existing.clone().unwrap_or_else(|| DemosFile {
            dt: 1.0 / self.rate,
            frames: plan.recorder.frame_names().to_vec(),
            demos: Vec::new(),
        });
        file.demos.push(demo.clone());
        write_json(output, &file).map_err(|e| Failure::new(Kind::File, e))?;
        eprintln!("{}: {} demo(s)", output.display(), file.demos.len());
        if self.to_trainer {
            let skill = self
                .skill
                .clone()
                .expect("clap requires --skill with --to-trainer");
            let one = DemosFile {
                demos: vec![demo.clone()],
                ..file
            };
            let trainer = |e: CliError| Failure::new(Kind::Trainer, e);
            let uploads = uploads(&one).map_err(|(index, source)| {
                trainer(
                    RemoteError::DemoShape {
                        path: output.to_path_buf(),
                        index,
                        source,
                    }
                    .into(),
                )
            })?;
            remote::run(
                &Target {
                    skill,
                    link: self.link.clone(),
                },
                Action::DemoAdd {
                    path: output.to_path_buf(),
                    uploads,
                },
            )
            .map_err(trainer)?;
        }
        Ok(())
    }
}

/// What `plan` made: the recorder, the file appended to.
struct Plan {
    recorder: Recorder,
    existing: Option<DemosFile>,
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
