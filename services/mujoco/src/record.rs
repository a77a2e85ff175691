//! `--record FILE`: the arms' joint positions during the run, for a renderer afterwards
//! (never rendered, nor written, from the loop). The loop stores each period's qpos and
//! simulated time in a [`Snapshot`] (atomic stores under a sequence count, never waited on);
//! a recorder thread samples it at [`RATE_HZ`] and appends JSON lines to FILE:
//!
//! ```text
//! {"scene": "<NAME>.scene.xml", "nq": 14, "joints": ["right_robot:panda0_joint1", ...], "rate_hz": 50}
//! {"t": 0.02, "qpos": [q0, q1, ...]}
//! ...
//! ```
//!
//! `t` is the simulated time (s, from the loop's first period), `qpos` the model's qpos in the
//! order of `joints` (one hinge each). The scene, as compiled (meshes by absolute path), is
//! written beside FILE as `<FILE>.scene.xml`, so that `mujoco.MjModel.from_xml_path` loads it
//! and `data.qpos[:] = qpos` poses it. The header names it by its file name, relative to the
//! recording's folder (as `skillspring.render` reads it): a FILE given as a relative path
//! would otherwise be resolved twice, and the folder can be moved. The recorder stops, flushing FILE, when the plant is
//! dropped (the loop's end).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Samples per second.
pub const RATE_HZ: f64 = 50.0;
/// The most joints a snapshot holds.
pub const MAX_Q: usize = 32;

/// The newest qpos and time, written by the loop, read by the recorder.
#[derive(Debug)]
pub struct Snapshot {
    /// Odd while a write is under way.
    seq: AtomicU64,
    time: AtomicU64,
    len: usize,
    qpos: [AtomicU64; MAX_Q],
}

impl Snapshot {
    pub fn new(len: usize) -> Self {
        Snapshot {
            seq: AtomicU64::new(0),
            time: AtomicU64::new(0),
            len: len.min(MAX_Q),
            qpos: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    /// The loop's write (a few relaxed stores; never waits).
    pub fn write_at(&self, time: f64, qpos: &[f64]) {
        let seq = self.seq.load(Ordering::Relaxed);
        self.seq.store(seq + 1, Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        self.time.store(time.to_bits(), Ordering::Relaxed);
        for (slot, q) in self.qpos.iter().zip(qpos).take(self.len) {
            slot.store(q.to_bits(), Ordering::Relaxed);
        }
        self.seq.store(seq + 2, Ordering::Release);
    }

    /// A consistent copy (retried while a write is under way); `None` if the writer kept
    /// writing through every try.
    pub fn read(&self) -> Option<(f64, Vec<f64>)> {
        for _ in 0..1000 {
            let before = self.seq.load(Ordering::Acquire);
            if before % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let time = f64::from_bits(self.time.load(Ordering::Relaxed));
            let q: Vec<f64> = self.qpos[..self.len]
                .iter()
                .map(|s| f64::from_bits(s.load(Ordering::Relaxed)))
                .collect();
            std::sync::atomic::fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == before {
                return Some((time, q));
            }
        }
        None
    }
}

/// The scene file beside `file`.
pub fn scene_path(file: &Path) -> PathBuf {
    let mut p = file.as_os_str().to_owned();
    p.push(".scene.xml");
    PathBuf::from(p)
}

/// The recorder thread; stopped and joined on drop.
#[derive(Debug)]
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<std::io::Result<u64>>>,
}

impl Recorder {
    /// Writes the scene and the header, then samples `snapshot` on a thread of its own.
    pub fn start(
        file: &Path,
        scene_xml: &str,
        joints: &[String],
        snapshot: Arc<Snapshot>,
    ) -> std::io::Result<Recorder> {
        let scene = scene_path(file);
        std::fs::write(&scene, scene_xml)?;
        let mut out = std::io::BufWriter::new(std::fs::File::create(file)?);
        // Written by hand for the documented key order.
        writeln!(
            out,
            r#"{{"scene": {}, "nq": {}, "joints": {}, "rate_hz": {}}}"#,
            serde_json::Value::from(scene.file_name().unwrap_or_default().to_string_lossy()),
            joints.len(),
            serde_json::Value::from(joints.to_vec()),
            RATE_HZ
        )?;
        out.flush()?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("mujoco-record".into())
                .spawn(move || sample(out, &snapshot, &stop))?
        };
        Ok(Recorder {
            stop,
            thread: Some(thread),
        })
    }
}

fn sample(mut out: impl Write, snapshot: &Snapshot, stop: &AtomicBool) -> std::io::Result<u64> {
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let mut next = std::time::Instant::now();
    let mut written = 0;
    let mut last_time = f64::NAN;
    // The newest state, unless it is the one written last (the loop not running, yet or any more).
    let mut write_new = |out: &mut dyn Write| -> std::io::Result<()> {
        if let Some((t, qpos)) = snapshot.read() {
            if t != last_time {
                writeln!(
                    out,
                    r#"{{"t": {}, "qpos": {}}}"#,
                    serde_json::Value::from(t),
                    serde_json::Value::from(qpos)
                )?;
                written += 1;
                last_time = t;
            }
        }
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) {
        next += period;
        write_new(&mut out)?;
        std::thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
    }
    // The last state too: a recording ends where the plant stopped, however short the run
    // (a run shorter than one sampling period, or a thread scheduled late, had no sample).
    write_new(&mut out)?;
    out.flush()?;
    Ok(written)
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            match thread.join() {
                Ok(Ok(n)) => tracing::info!(samples = n, "recording written"),
                Ok(Err(e)) => tracing::error!(%e, "cannot write the recording"),
                Err(_) => tracing::error!("the recorder thread panicked"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorder_writes_the_header_then_a_line_per_new_sample() {
        let snapshot = Arc::new(Snapshot::new(2));
        snapshot.write_at(0.0, &[0.0, 0.0]);
        let joints = ["a".to_string(), "b".to_string()];
        let dir = std::env::temp_dir().join(format!("skillspring-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("run.jsonl");
        let recorder = Recorder::start(&file, "<mujoco/>", &joints, Arc::clone(&snapshot)).unwrap();
        // A "loop" at 1 kHz for 0.3 s.
        let t0 = std::time::Instant::now();
        let mut k = 0u32;
        while t0.elapsed() < Duration::from_millis(300) {
            k += 1;
            let t = f64::from(k) * 1e-3;
            snapshot.write_at(t, &[t, -t]);
            std::thread::sleep(Duration::from_millis(1));
        }
        drop(recorder);
        let text = std::fs::read_to_string(&file).unwrap();
        let mut lines = text.lines();
        let header: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
        assert_eq!(header["nq"], 2);
        assert_eq!(header["joints"], serde_json::json!(["a", "b"]));
        assert_eq!(header["rate_hz"], RATE_HZ);
        // The scene by its name, read from the recording's folder.
        let scene = header["scene"].as_str().unwrap();
        assert_eq!(Path::new(scene).parent(), Some(Path::new("")), "{scene}");
        let beside = file.parent().unwrap().join(scene);
        assert_eq!(std::fs::read_to_string(beside).unwrap(), "<mujoco/>");
        assert!(text.starts_with(r#"{"scene": "#), "{text}");
        let samples: Vec<serde_json::Value> =
            lines.map(|l| serde_json::from_str(l).unwrap()).collect();
        // 50 Hz for 0.3 s: about 15 (a loaded machine sleeps longer).
        println!("{} samples", samples.len());
        assert!((5..=20).contains(&samples.len()), "{}", samples.len());
        let mut last = -1.0;
        for s in &samples {
            let t = s["t"].as_f64().unwrap();
            let q = s["qpos"].as_array().unwrap();
            // Each sample is one write, never half of two.
            assert_eq!(q[0].as_f64().unwrap(), t);
            assert_eq!(q[1].as_f64().unwrap(), -t);
            assert!(t > last, "{t} after {last}");
            last = t;
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
