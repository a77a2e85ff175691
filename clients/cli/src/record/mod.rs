//! `skill record`: one demonstration from live pose sources (a mocap bridge's named streams,
//! ROS 2 topics, a robot's effectors under kinesthetic teaching, fixed poses). Every sample is
//! kept with its capture time while recording (and, with `--mcap`, logged as it arrived);
//! at the end the sources are put on one clock (`resample`), optionally smoothed, and the demo
//! is written (appended with `--append`) and sent to the trainer with `--to-trainer`.

pub mod resample;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::Args;
use skillspring_proto::files::{Demo, DemosFile};
use skillspring_proto::keys::check_name;
use skillspring_proto::ros2::MAX_PAYLOAD;
use skillspring_proto::sources::{pose_of, PoseSource};
use skillspring_proto::wire::unix_ns;
use zenoh::sample::Sample;

use crate::connection::LinkArgs;
use crate::error::CliError;
use crate::io::{read_json, write_json};
use crate::mcap_log::{LoggedSample, McapLog};
use crate::remote::{self, demos::uploads, Action, RemoteError, Target};
use resample::{Series, Timed};

/// Longest recording (s), and the most samples kept per source: 10 minutes at 1 kHz.
pub const MAX_SECONDS: f64 = 600.0;
pub const MAX_SAMPLES: usize = 600_000;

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

/// One role of the recording: what it reads and what it received.
struct Track {
    label: String,
    source: PoseSource,
    key: Option<String>,
    /// --max-gap-ms, for the live line's gap count.
    max_gap_ns: u64,
    received: Mutex<Received>,
}

#[derive(Default)]
struct Received {
    samples: Vec<Timed>,
    refused: u64,
    last_refusal: Option<String>,
    /// Gaps longer than the bound seen so far (the live line), and the newest capture time.
    gaps: u64,
    newest_ns: Option<u64>,
    /// Over MAX_SAMPLES: the rest was not kept.
    overflowed: bool,
    /// Samples in the live line's current second.
    window: u64,
}

impl RecordArgs {
    pub fn run(self) -> Result<(), CliError> {
        let plan = self.plan()?;
        let runtime = skillspring_service::runtime(2).map_err(RemoteError::Runtime)?;
        let recorded = runtime.block_on(self.record(&plan))?;
        drop(runtime);
        let demo = self.finish(&plan, recorded)?;
        self.write(&plan, demo)
    }

    /// The flags checked, and the tracks to record.
    fn plan(&self) -> Result<Plan, CliError> {
        let usage = |m: String| CliError::Usage(m);
        if !(self.rate.is_finite() && (1.0..=1000.0).contains(&self.rate)) {
            return Err(usage(format!(
                "--rate must be 1..=1000 Hz, got {}",
                self.rate
            )));
        }
        if !(self.max_gap_ms.is_finite() && self.max_gap_ms > 0.0) {
            return Err(usage(format!(
                "--max-gap-ms must be positive, got {}",
                self.max_gap_ms
            )));
        }
        match self.seconds {
            Some(s) if !(s.is_finite() && s > 0.0 && s <= MAX_SECONDS) => {
                return Err(usage(format!(
                    "--seconds must be in (0, {MAX_SECONDS}], got {s}"
                )))
            }
            None if !std::io::stdin().is_terminal() => {
                return Err(usage(
                    "give --seconds (stdin is not a terminal, so Enter cannot end the recording)"
                        .into(),
                ))
            }
            _ => {}
        }
        if let Some(s) = self.smooth {
            if !(s.is_finite() && s > 0.0) {
                return Err(usage(format!(
                    "--smooth must be a positive number of seconds, got {s}"
                )));
            }
        }
        if let Some(skill) = &self.skill {
            check_name("skill", skill).map_err(|e| usage(e.to_string()))?;
        }
        let keys = skillspring_proto::keys::Keys::new(self.link.prefix())
            .map_err(|e| usage(e.to_string()))?;
        let mut roles = vec![("hand".to_string(), self.hand.clone())];
        let mut frame_names = Vec::new();
        for f in &self.frames {
            let (name, source) = f
                .split_once('=')
                .ok_or_else(|| usage(format!("--frame {f}: expected NAME=SOURCE")))?;
            check_name("frame", name).map_err(|e| usage(format!("--frame {f}: {e}")))?;
            if frame_names.iter().any(|n| n == name) {
                return Err(usage(format!("--frame {name} is given twice")));
            }
            let source: PoseSource = source
                .parse()
                .map_err(|e| usage(format!("--frame {f}: {e}")))?;
            frame_names.push(name.to_string());
            roles.push((format!("frame {name}"), source));
        }
        if let Some(input) = &self.input {
            roles.push(("input".to_string(), input.clone()));
        }
        let tracks = roles
            .into_iter()
            .map(|(label, source)| {
                let key = source
                    .key(&keys, self.ros_domain)
                    .map_err(|e| usage(e.to_string()))?;
                Ok(Arc::new(Track {
                    label,
                    source,
                    key,
                    max_gap_ns: (self.max_gap_ms * 1e6) as u64,
                    received: Mutex::new(Received::default()),
                }))
            })
            .collect::<Result<Vec<_>, CliError>>()?;
        let existing = if self.append && self.output.exists() {
            let file: DemosFile = read_json(&self.output)?;
            let dt = 1.0 / self.rate;
            if file.frames != frame_names || (file.dt - dt).abs() > 1e-12 * dt.max(1.0) {
                return Err(usage(format!(
                    "{}: --append needs the same frames ({:?}) and rate ({} Hz) as the file, which has {:?} at {} Hz",
                    self.output.display(),
                    frame_names,
                    self.rate,
                    file.frames,
                    1.0 / file.dt
                )));
            }
            Some(file)
        } else {
            None
        };
        Ok(Plan {
            tracks,
            frame_names,
            existing,
        })
    }

    /// Subscribes to every source and keeps what arrives until --seconds, Enter or Ctrl-C.
    async fn record(&self, plan: &Plan) -> Result<Recorded, CliError> {
        let mut shutdown = skillspring_service::Shutdown::new();
        let session = self.link.open_streaming().await?;
        // Taken out at the end: a callback still running then finds None and logs nothing.
        let log = match &self.mcap {
            Some(path) => Some(Arc::new(Mutex::new(Some(McapLog::create(path)?)))),
            None => None,
        };
        let mut subscribers = Vec::new();
        for track in &plan.tracks {
            let Some(key) = &track.key else { continue };
            let (t, log) = (Arc::clone(track), log.clone());
            let subscriber = session
                .declare_subscriber(key.as_str())
                .callback(move |sample| receive(&t, log.as_deref(), &sample))
                .await
                .map_err(|e| CliError::Usage(format!("cannot subscribe to {key}: {e}")))?;
            subscribers.push(subscriber);
        }
        let how = match self.seconds {
            Some(s) => format!("for {s} s"),
            None => "until Enter (or Ctrl-C)".to_string(),
        };
        eprintln!(
            "recording {} source(s) {how} at {} Hz into {}",
            subscribers.len(),
            self.rate,
            self.output.display()
        );
        let enter = tokio::sync::Notify::new();
        let enter = Arc::new(enter);
        if self.seconds.is_none() {
            let e = Arc::clone(&enter);
            // A plain thread: stdin blocks, and the runtime must not wait for it at exit.
            std::thread::spawn(move || {
                let mut line = String::new();
                let _ = std::io::stdin().read_line(&mut line);
                e.notify_one();
            });
        }
        let started = Instant::now();
        let limit = Duration::from_secs_f64(self.seconds.unwrap_or(MAX_SECONDS));
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        tick.tick().await;
        let why = loop {
            tokio::select! {
                _ = tokio::time::sleep_until((started + limit).into()) => break "done",
                _ = shutdown.signalled() => break "interrupted (the demo is kept)",
                _ = enter.notified() => break "stopped",
                _ = tick.tick() => live_lines(&plan.tracks),
            }
        };
        drop(subscribers);
        let _ = session.close().await;
        eprintln!(
            "recording {why} after {:.1} s",
            started.elapsed().as_secs_f64()
        );
        if let Some(log) = log {
            let taken = log.lock().unwrap_or_else(|p| p.into_inner()).take();
            if let Some(log) = taken {
                log.finish()?;
            }
            let path = self.mcap.as_deref().unwrap_or(Path::new(""));
            eprintln!("every received sample is logged in {}", path.display());
        }
        Ok(Recorded)
    }

    /// The recording on one clock, as a demo.
    fn finish(&self, plan: &Plan, _: Recorded) -> Result<Demo, CliError> {
        let series: Vec<(Series, String)> = plan
            .tracks
            .iter()
            .map(|t| {
                let r = t.received.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(why) = &r.last_refusal {
                    eprintln!(
                        "{}: {} samples refused, the last: {why}",
                        t.label, r.refused
                    );
                }
                if r.overflowed {
                    eprintln!(
                        "{}: more than {MAX_SAMPLES} samples: the rest was not kept",
                        t.label
                    );
                }
                let series = match &t.source {
                    PoseSource::Fixed(p) => Series::Fixed(*p),
                    _ => Series::Sampled {
                        label: format!("{} ({})", t.label, t.source),
                        samples: resample::sorted(r.samples.clone()),
                    },
                };
                (series, t.key.clone().unwrap_or_default())
            })
            .collect();
        let refs: Vec<(&Series, &str)> = series.iter().map(|(s, k)| (s, k.as_str())).collect();
        let max_gap_ns = (self.max_gap_ms * 1e6) as u64;
        let clock = resample::clock(&refs, self.rate, max_gap_ns)
            .map_err(|e| CliError::Usage(e.to_string()))?;
        let mut poses = series.iter().map(|(s, _)| resample::resample(s, &clock));
        let hand = poses.next().expect("the hand is the first track");
        let frames: Vec<_> = poses.by_ref().take(plan.frame_names.len()).collect();
        let input = poses.next();
        let mut demo = resample::demo(&hand, &frames, input.as_deref());
        if let Some(window_s) = self.smooth {
            smooth_demo(&mut demo, 1.0 / self.rate, window_s)?;
        }
        eprintln!(
            "one demo of {} samples ({:.2} s at {} Hz)",
            clock.ticks,
            clock.ticks as f64 / self.rate,
            self.rate
        );
        Ok(demo)
    }

    /// Writes (or appends) the demo, then sends it to the trainer if asked.
    fn write(&self, plan: &Plan, demo: Demo) -> Result<(), CliError> {
        let mut file = plan.existing.clone().unwrap_or_else(|| DemosFile {
            dt: 1.0 / self.rate,
            frames: plan.frame_names.clone(),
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

/// What `plan` made: the tracks, the frames' names, the file appended to.
struct Plan {
    tracks: Vec<Arc<Track>>,
    frame_names: Vec<String>,
    existing: Option<DemosFile>,
}

/// The recording is over (the samples are in the tracks).
struct Recorded;

/// One sample of a track: logged as it arrived, then read as the source reads it and kept
/// with its capture time; a sample over the size bound or not a pose is counted and dropped.
fn receive(track: &Track, log: Option<&Mutex<Option<McapLog>>>, sample: &Sample) {
    let key = sample.key_expr().as_str();
    let payload = sample.payload().to_bytes();
    let encoding = sample.encoding().to_string();
    if let Some(log) = log {
        let arrived = unix_ns();
        let logged = LoggedSample {
            key: key.to_string(),
            encoding: encoding.clone(),
            payload: payload.to_vec(),
            attachment: sample.attachment().map(|a| a.to_bytes().to_vec()),
            log_time_ns: arrived,
            publish_time_ns: sample
                .timestamp()
                .and_then(|t| {
                    t.get_time()
                        .to_system_time()
                        .duration_since(std::time::UNIX_EPOCH)
                        .ok()
                })
                .map_or(arrived, |d| d.as_nanos() as u64),
        };
        let mut log = log.lock().unwrap_or_else(|p| p.into_inner());
        if let Err(e) = log.as_mut().map_or(Ok(()), |l| l.write(&logged)) {
            drop(log);
            return refuse(track, format!("not logged to the MCAP file: {e}"));
        }
    }
    if payload.len() > MAX_PAYLOAD {
        return refuse(
            track,
            format!("{} bytes, over the limit of {MAX_PAYLOAD}", payload.len()),
        );
    }
    let pose = match track.source.decode(key, &encoding, &payload) {
        Ok(Some(frame)) => pose_of(&frame, &track.source).map(|p| (frame.captured_ns, p)),
        Ok(None) => return,
        Err(e) => Err(e),
    };
    let (captured_ns, pose) = match pose {
        Ok(p) => p,
        Err(e) => return refuse(track, e.to_string()),
    };
    let mut r = track.received.lock().unwrap_or_else(|p| p.into_inner());
    if r.samples.len() >= MAX_SAMPLES {
        r.overflowed = true;
        return;
    }
    r.samples.push(Timed { captured_ns, pose });
    r.window += 1;
    if let Some(newest) = r.newest_ns {
        if captured_ns > newest && captured_ns - newest > track.max_gap_ns {
            r.gaps += 1;
        }
    }
    r.newest_ns = Some(r.newest_ns.map_or(captured_ns, |n| n.max(captured_ns)));
}

fn refuse(track: &Track, why: String) {
    let mut r = track.received.lock().unwrap_or_else(|p| p.into_inner());
    r.refused += 1;
    r.last_refusal = Some(why);
}

/// Every second, one line per source: the rate seen, the age of its newest pose, its gaps.
fn live_lines(tracks: &[Arc<Track>]) {
    let now = unix_ns();
    for t in tracks {
        if t.key.is_none() {
            continue;
        }
        let mut r = t.received.lock().unwrap_or_else(|p| p.into_inner());
        let rate = std::mem::take(&mut r.window);
        let age = match r.newest_ns {
            Some(c) if now >= c => format!("{:.0} ms", (now - c) as f64 / 1e6),
            Some(_) => "ahead of this clock".to_string(),
            None => "no pose yet".to_string(),
        };
        eprintln!(
            "  {:<16} {:>6} Hz  age {age:<10} gaps {}  refused {}  ({})",
            t.label, rate, r.gaps, r.refused, t.source
        );
    }
}

/// The hand's positions smoothed and its derivatives from the same local fit (`--smooth`).
fn smooth_demo(demo: &mut Demo, dt: f64, window_s: f64) -> Result<(), CliError> {
    use nalgebra::DVector;
    let t: Vec<f64> = (1..=demo.x.len()).map(|n| n as f64 * dt).collect();
    let x: Vec<DVector<f64>> = demo
        .x
        .iter()
        .map(|r| DVector::from_column_slice(r))
        .collect();
    let fit = skillspring_model::smooth::local_polynomial(&t, &x, window_s)
        .map_err(|e| CliError::Usage(format!("--smooth {window_s}: {e}")))?;
    let rows = |v: Vec<DVector<f64>>| v.iter().map(|r| r.as_slice().to_vec()).collect();
    demo.x = rows(fit.x);
    demo.dx = Some(rows(fit.dx));
    demo.ddx = Some(rows(fit.ddx));
    Ok(())
}
