//! `skill bench`: wall time of a full EM fit and of one real-time tick, as one JSON object.
//!
//! EM: median over `repeat` fits of initialisation + EM on data already loaded and projected
//! (the quantity `np_tpgmm.py` reports as `median_s`). Tick: every frame is set to a slightly
//! different pose before each tick, so the product of Gaussians is redone every time (the
//! worst case, as with a live hand frame), then GMR, gains and eq. (1). When the demos carry
//! `q` the tick is the oriented one (`Reproducer::tick_oriented`, docs/method.md item 12), from
//! the first sample's q at rest, and the orientation's Gauss–Newton figures are printed too.

use std::hint::black_box;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use skillspring_model::demos::CheckedDemo;
use skillspring_model::em::threads_for;
use skillspring_model::em::EmFit;
use skillspring_model::model::TrainedModel;
use skillspring_model::orientation::OrientationCommand;
use skillspring_model::realtime::{Reproducer, ReproducerError, ReproducerOptions};
use skillspring_model::train::{
    fit_prepared_with_threads, prepare, trained_model, Prepared, TrainError,
};
use skillspring_proto::{DemosFile, TrainingSettings, DEFAULT_KP};

use crate::error::CliError;
use crate::io::read_json;

#[derive(Args)]
pub struct BenchArgs {
    demos: PathBuf,
    #[arg(long)]
    components: usize,
    #[arg(long, default_value_t = DEFAULT_KP)]
    kp: f64,
    /// Full EM fits to time (the median is reported).
    #[arg(long, default_value_t = 20)]
    repeat: usize,
    /// Real-time ticks to time, every frame changed before each.
    #[arg(long, default_value_t = 20_000)]
    ticks: usize,
    /// Change only this frame (by name; repeat for more) before each timed tick, the others
    /// held: e.g. `--moving other_hand`, the other arm's pose, new every period [default:
    /// every frame].
    #[arg(long, value_name = "FRAME")]
    moving: Vec<String>,
    /// Threads the EM splits its components over (the model is the same with any) [default:
    /// two from 100 000 samples x components x frames on, at most the machine's; else one].
    #[arg(long)]
    threads: Option<usize>,
}

/// Ticks run first, untimed, to warm caches up.
const WARM_UP: usize = 100;

fn percentile(sorted: &[u64], q: f64) -> u64 {
    let idx = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[idx]
}

/// `tick(n)` for n in 0..WARM_UP + ticks, each returning the nanoseconds it timed; the timings
/// after the warm-up, sorted.
fn timed_ticks(
    ticks: usize,
    mut tick: impl FnMut(usize) -> Result<u64, CliError>,
) -> Result<Vec<u64>, CliError> {
    let mut ns = Vec::with_capacity(ticks);
    for n in 0..ticks + WARM_UP {
        let elapsed = tick(n)?;
        if n >= WARM_UP {
            ns.push(elapsed);
        }
    }
    ns.sort_unstable();
    Ok(ns)
}

/// `repeat` (>= 1) full EM fits: their wall times, sorted, and the last fit.
fn time_em(
    prepared: &Prepared,
    repeat: usize,
    threads: usize,
) -> Result<(Vec<f64>, EmFit), TrainError> {
    let mut times = Vec::with_capacity(repeat);
    let mut fit = None;
    for _ in 0..repeat {
        let start = Instant::now();
        let f = fit_prepared_with_threads(prepared, threads, |_| ControlFlow::Continue(()))?;
        times.push(start.elapsed().as_secs_f64());
        fit = Some(black_box(f));
    }
    times.sort_by(f64::total_cmp);
    Ok((times, fit.expect("repeat >= 1")))
}

impl BenchArgs {
    pub fn run(self) -> Result<(), CliError> {
        let BenchArgs {
            demos,
            components,
            kp,
            repeat,
            ticks,
            moving,
            threads,
        } = self;
        run(&demos, components, kp, (repeat, threads), ticks, &moving)
    }
}

fn run(
    demos: &Path,
    components: usize,
    kp: f64,
    (repeat, threads): (usize, Option<usize>),
    ticks: usize,
    moving: &[String],
) -> Result<(), CliError> {
    if repeat == 0 || ticks == 0 {
        return Err(CliError::Usage(
            "--repeat and --ticks must be at least 1".into(),
        ));
    }
    let (prepared, moves) = prepare_bench(demos, components, kp, moving)?;
    let data = &prepared.data;
    let threads = match (threads, &prepared.q) {
        // The orientation's EM runs on one thread.
        (_, Some(_)) => 1,
        (Some(t), None) => t.max(1),
        (None, None) => threads_for(data.samples(), components, data.local.len()),
    };
    let (times, fit) = time_em(&prepared, repeat, threads).map_err(train_error(demos))?;
    let em_median_s = times[times.len() / 2];
    let model = trained_model(&prepared, fit);
    let demo = &prepared.demos.demos[0];
    let (ns, path) = time_ticks(demo, &model, &moves, ticks, false)?;
    // The dynamic path side by side, when the model runs a fixed-size one.
    let dynamic = match path.as_str() {
        "dynamic" => serde_json::Value::Null,
        _ => time_ticks(demo, &model, &moves, ticks, true)?.0.json(),
    };
    let names = &prepared.demos.frame_names;
    let out = serde_json::json!({
        "em_median_s": em_median_s,
        "em_min_s": times[0],
        "iterations": model.info.iterations,
        "log_likelihood": model.info.log_likelihood,
        "tick_median_ns": percentile(&ns.tick, 0.5),
        "tick_p99_ns": percentile(&ns.tick, 0.99),
        "tick_max_ns": ns.tick[ns.tick.len() - 1],
        "tick_command_median_ns": percentile(&ns.command, 0.5),
        "tick_command_p99_ns": percentile(&ns.command, 0.99),
        "tick_command_max_ns": ns.command[ns.command.len() - 1],
        "tick_static_median_ns": percentile(&ns.unchanged, 0.5),
        "tick_static_p99_ns": percentile(&ns.unchanged, 0.99),
        "orientation": ns.orientation.as_ref().map(GaussNewton::json),
        "tick_path": path,
        "dynamic": dynamic,
        "points": prepared.data.samples(),
        "components": components,
        "frames": model.gmm.frames(),
        "moving": names.iter().zip(&moves).filter(|(_, m)| **m).map(|(n, _)| n).collect::<Vec<_>>(),
        "dim": model.gmm.out_dim(),
        "input_dim": model.gmm.input_dim,
        "repeat": repeat,
        "threads": threads,
        "ticks": ticks,
    });
    println!("{out}");
    Ok(())
}

/// A training error on the demos of `demos`.
fn train_error(demos: &Path) -> impl Fn(TrainError) -> CliError + '_ {
    |source| CliError::Train {
        path: demos.to_path_buf(),
        source,
    }
}

/// The demos loaded and prepared for training with K = `components` and `kp`, and which of
/// their frames change before each tick (`moving`'s, every frame if it is empty).
fn prepare_bench(
    demos: &Path,
    components: usize,
    kp: f64,
    moving: &[String],
) -> Result<(Prepared, Vec<bool>), CliError> {
    let file: DemosFile = read_json(demos)?;
    let mut settings = TrainingSettings::with_components(components);
    settings.kp = kp;
    let prepared = prepare(&file, &settings).map_err(train_error(demos))?;
    let names = &prepared.demos.frame_names;
    if let Some(unknown) = moving.iter().find(|m| !names.contains(m)) {
        return Err(CliError::Usage(format!(
            "--moving {unknown}: the demos' frames are {}",
            names.join(", ")
        )));
    }
    let moves: Vec<bool> = names
        .iter()
        .map(|n| moving.is_empty() || moving.contains(n))
        .collect();
    Ok((prepared, moves))
}

/// The three timings of `ticks` real-time ticks (each sorted, after the warm-up).
struct TickTimes {
    /// The frames in `moves` changed before each tick: a new situation every time.
    tick: Vec<u64>,
    /// The same without the relevance (the reproducer computes it on its telemetry ticks only,
    /// 1 in 10 by default): the command alone.
    command: Vec<u64>,
    /// The situation unchanged: GMR, gains and eq. (1) only.
    unchanged: Vec<u64>,
    /// The orientation's Gauss–Newton figures over the ticks with moving frames, for a model
    /// with orientation.
    orientation: Option<GaussNewton>,
}

impl TickTimes {
    /// The medians and p99s (ns), for the dynamic path's side-by-side figures.
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "tick_median_ns": percentile(&self.tick, 0.5),
            "tick_p99_ns": percentile(&self.tick, 0.99),
            "tick_command_median_ns": percentile(&self.command, 0.5),
            "tick_command_p99_ns": percentile(&self.command, 0.99),
            "tick_static_median_ns": percentile(&self.unchanged, 0.5),
        })
    }
}

/// The Gauss–Newton steps and last step sizes (rad) of the orientation's product and GMR,
/// one entry per timed tick (`OrientationCommand`'s figures), and the ticks that did not
/// converge within the budget (a tick error that the loop holds on; here counted and timed).
#[derive(Default)]
struct GaussNewton {
    product_steps: Vec<u64>,
    product_residual: Vec<f64>,
    gmr_steps: Vec<u64>,
    gmr_residual: Vec<f64>,
    not_converged: usize,
}

impl GaussNewton {
    fn push(&mut self, c: &OrientationCommand) {
        self.product_steps.push(c.product_steps as u64);
        self.product_residual.push(c.product_residual);
        self.gmr_steps.push(c.gmr_steps as u64);
        self.gmr_residual.push(c.gmr_residual);
    }

    fn json(&self) -> serde_json::Value {
        let steps = |v: &[u64]| {
            let mut v = v.to_vec();
            v.sort_unstable();
            serde_json::json!({"median": percentile(&v, 0.5), "max": v[v.len() - 1]})
        };
        let residual = |v: &[f64]| {
            let mut v = v.to_vec();
            v.sort_by(f64::total_cmp);
            serde_json::json!({"median": v[v.len() / 2], "max": v[v.len() - 1]})
        };
        serde_json::json!({
            "product_steps": steps(&self.product_steps),
            "product_residual": residual(&self.product_residual),
            "gmr_steps": steps(&self.gmr_steps),
            "gmr_residual": residual(&self.gmr_residual),
            "not_converged": self.not_converged,
        })
    }
}

/// One real-time tick at `u` from the state `(x, dx)`, with the hand at `q` at rest when the
/// model has orientation: `Ok(true)` when it commanded, `Ok(false)` when the orientation did
/// not converge within its budget (the loop would hold; counted).
fn one_tick(
    reproducer: &mut Reproducer,
    u: &[f64],
    (x, dx): (&[f64], &[f64]),
    q: Option<[f64; 4]>,
) -> Result<bool, CliError> {
    let result = match q {
        Some(q) => reproducer.tick_oriented(u, x, dx, q, [0.0; 3]).map(|_| ()),
        None => reproducer.tick(u, x, dx).map(|_| ()),
    };
    match result {
        Ok(()) => Ok(true),
        Err(ReproducerError::NotConverged { .. }) => Ok(false),
        Err(e) => Err(CliError::Usage(e.to_string())),
    }
}

/// Times the model's real-time ticks along `demo`'s first state (and orientation, when the
/// model has one), its times as the input; on the dynamic path with `dynamic`, otherwise on
/// the one the reproducer chose (returned as `Reproducer::tick_path` names it).
fn time_ticks(
    demo: &CheckedDemo,
    model: &TrainedModel,
    moves: &[bool],
    ticks: usize,
    dynamic: bool,
) -> Result<(TickTimes, String), CliError> {
    let mut reproducer = Reproducer::new(
        &model.gmm,
        ReproducerOptions::constant(model.info.kp, model.info.kv),
    )
    .map_err(|e| CliError::Usage(e.to_string()))?;
    if dynamic {
        reproducer.use_dynamic_tick();
    }
    let path = reproducer.tick_path();
    let q = reproducer
        .has_orientation()
        .then(|| demo.orientation.as_ref().map(|o| o.q[0]))
        .flatten();
    let poses: Vec<_> = demo.frames.iter().map(|f| f[0].clone()).collect();
    let d = model.gmm.out_dim();
    let (x, dx) = (demo.x[0].as_slice().to_vec(), vec![0.0; d]);
    let mut u = vec![0.0; model.gmm.input_dim];
    let mut moved: Vec<_> = poses.clone();
    let steps = demo.t.len();
    let mut gauss_newton = q.map(|_| GaussNewton::default());
    // One tick with the moving frames changed first: a new situation every time.
    let mut moving_tick = |reproducer: &mut Reproducer, n: usize| {
        // The frames drift by a micrometre a tick.
        let wobble = 1e-6 * ((n % 97) as f64);
        for (m, p) in moved.iter_mut().zip(&poses) {
            m.b.copy_from(&p.b);
            m.b[0] += wobble;
        }
        u.iter_mut().for_each(|v| *v = demo.t[n % steps]);
        let start = Instant::now();
        for (j, m) in moved.iter().enumerate().filter(|(j, _)| moves[*j]) {
            reproducer
                .set_frame(j, m)
                .map_err(|e| CliError::Usage(e.to_string()))?;
        }
        let converged = black_box(one_tick(reproducer, &u, (&x, &dx), q)?);
        let elapsed = start.elapsed().as_nanos() as u64;
        if let (Some(g), Some(c)) = (&mut gauss_newton, reproducer.orientation_command()) {
            g.push(c);
            g.not_converged += usize::from(!converged);
        }
        Ok(elapsed)
    };
    let tick = timed_ticks(ticks, |n| moving_tick(&mut reproducer, n))?;
    reproducer.set_relevance(false);
    let command = timed_ticks(ticks, |n| moving_tick(&mut reproducer, n))?;
    reproducer.set_relevance(true);
    let unchanged = timed_ticks(ticks, |n| {
        u.iter_mut().for_each(|v| *v = demo.t[n % steps]);
        let start = Instant::now();
        black_box(one_tick(&mut reproducer, &u, (&x, &dx), q)?);
        Ok(start.elapsed().as_nanos() as u64)
    })?;
    Ok((
        TickTimes {
            tick,
            command,
            unchanged,
            orientation: gauss_newton,
        },
        path,
    ))
}
