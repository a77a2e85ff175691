//! `Reproducer::tick` (and `tick_oriented`, for a skill with orientation) does not touch the
//! heap, even in its worst case: every frame moved before
//! every tick, so that the product of Gaussians (eq. 3), the GMR constants, the relevance and
//! the stiffness bounds are all redone. A counting global allocator sees every allocation made
//! on the test's thread while counting is on.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::DVector;
use skillspring_model::frame::Frame;
use skillspring_model::orientation::integrate;
use skillspring_model::rng::Rng;
use skillspring_model::stiffness::Stiffness;
use skillspring_model::synthetic::{
    random_situation, reach_demos, reach_demos_oriented, rotation, ReachTask,
};
use skillspring_model::train::train;
use skillspring_model::{Reproducer, ReproducerOptions};
use skillspring_proto::TrainingSettings;

struct CountingAllocator;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // `const` and `Cell<bool>`: no lazy initialisation and no destructor, so reading it inside
    // the allocator cannot itself allocate.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note_allocation() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Allocations made by `f` on this thread.
fn allocations_in<T>(f: impl FnOnce() -> T) -> (usize, T) {
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let out = f();
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));
    // Other tests run on other threads and are not counted; this thread runs only `f` meanwhile.
    (after - before, out)
}

#[test]
fn the_counter_sees_an_allocation() {
    let (n, v) = allocations_in(|| std::hint::black_box(Vec::<u8>::with_capacity(1)));
    assert!(n >= 1, "a Vec::with_capacity(1) went uncounted");
    drop(v);
    let (n, mut v) = allocations_in(|| std::hint::black_box(vec![0u64; 1]));
    assert_eq!(n, 1);
    let (n, ()) = allocations_in(|| v.reserve(100));
    assert_eq!(n, 1, "a realloc went uncounted");
    let (n, ()) = allocations_in(|| {
        std::hint::black_box(1 + 1);
    });
    assert_eq!(n, 0);
}

const TICKS: usize = 300;

fn tick_with_moving_frames(stiffness: Stiffness, oriented: bool) {
    let task = ReachTask {
        dim: 3,
        demos: 6,
        ..ReachTask::default()
    };
    let demos = match oriented {
        true => reach_demos_oriented(&task).unwrap(),
        false => reach_demos(&task),
    };
    let model = train(&demos, &TrainingSettings::with_components(6), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let (k, p, d) = (
        model.gmm.components(),
        model.gmm.frames(),
        model.gmm.out_dim(),
    );
    assert_eq!((k, p, d), (6, 3, 3));
    let options = ReproducerOptions {
        stiffness,
        ..ReproducerOptions::constant(model.info.kp, model.info.kv)
    };
    assert!(options.relevance, "the worst case includes the relevance");
    let mut reproducer = Reproducer::new(&model.gmm, options).unwrap();

    // Every frame pose of every tick, built before counting: each tick sees new poses.
    let mut rng = Rng::seed(77);
    // A new random situation every tick for the position; with orientation, a situation the
    // demos cover, every frame turned and moved a little more each tick (a random one every
    // tick can make a component's frames disagree by half a turn, where the manifold's product
    // runs out of its budget and the tick holds, as it must).
    let base = random_situation(d, true, &mut rng).frames();
    let situations: Vec<Vec<Frame>> = (0..TICKS)
        .map(|n| match oriented {
            false => random_situation(d, true, &mut rng).frames(),
            true => base
                .iter()
                .map(|f| {
                    let s = n as f64 / TICKS as f64;
                    let turn = rotation(3, 0.3 * s * rng.uniform(), (0.1 * s, -0.1 * s));
                    Frame {
                        a: &turn * &f.a,
                        b: &f.b + DVector::from_element(3, 0.05 * s),
                    }
                })
                .collect(),
        })
        .collect();
    // The same poses row-major, for `set_frame_rows` on every other tick.
    let rows: Vec<Vec<(Vec<f64>, Vec<f64>)>> = situations
        .iter()
        .map(|frames| {
            frames
                .iter()
                .map(|f| (f.a.transpose().as_slice().to_vec(), f.b.as_slice().to_vec()))
                .collect()
        })
        .collect();
    let (mut x, mut dx) = (vec![0.0; d], vec![0.0; d]);
    let mut u = [0.0];

    for (j, f) in situations[0].iter().enumerate() {
        reproducer.set_frame(j, f).unwrap();
    }
    // The hand's orientation and angular velocity, integrated with the orientation's commands.
    let (mut q, mut omega) = (skillspring_proto::quat::IDENTITY, [0.0; 3]);
    reproducer.tick_oriented(&u, &x, &dx, q, omega).unwrap();
    assert_eq!(reproducer.has_orientation(), oriented);

    let mut trace = DVector::zeros(d);
    let mut turned = 0.0;
    let (allocations, result) = allocations_in(|| -> Result<(), String> {
        for (n, frames) in situations.iter().enumerate() {
            for (j, f) in frames.iter().enumerate() {
                if n % 2 == 0 {
                    reproducer.set_frame(j, f).map_err(|e| e.to_string())?;
                } else {
                    let (a, b) = &rows[n][j];
                    reproducer
                        .set_frame_rows(j, a, b)
                        .map_err(|e| e.to_string())?;
                }
            }
            u[0] = (n + 1) as f64 * model.info.dt;
            reproducer
                .tick_oriented(&u, &x, &dx, q, omega)
                .map_err(|e| e.to_string())?;
            let (command, orientation) = reproducer.last();
            for r in 0..d {
                dx[r] += command.ddx[r] * model.info.dt;
                x[r] += dx[r] * model.info.dt;
            }
            trace += &command.attractor;
            if let Some(o) = orientation {
                integrate(&mut q, &mut omega, o.angular_acceleration, model.info.dt);
                turned += o.angular_acceleration.iter().map(|a| a.abs()).sum::<f64>();
            }
        }
        Ok(())
    });
    result.unwrap();
    // The ticks did real work: the attractor is finite and follows the moving goals.
    assert!(trace.iter().all(|v| v.is_finite()));
    assert!(trace.norm() > 0.0);
    assert_eq!(turned > 0.0, oriented, "the orientation was commanded");
    // And the row-major poses were the same frames: the last tick's world Gaussians match a
    // reproducer given the same last poses through `set_frame`.
    let mut check = Reproducer::new(&model.gmm, options).unwrap();
    for (j, f) in situations[TICKS - 1].iter().enumerate() {
        check.set_frame(j, f).unwrap();
    }
    let (mu_check, _) = check.world_gaussians().unwrap();
    let mu_check = mu_check.to_vec();
    let (mu_rows, _) = reproducer.world_gaussians().unwrap();
    for (a, b) in mu_rows.iter().zip(&mu_check) {
        assert!((a - b).amax() < 1e-12);
    }
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in {TICKS} ticks with {stiffness:?} (orientation: {oriented})"
    );
}

#[test]
fn tick_with_every_frame_moving_does_not_allocate_with_constant_gains() {
    tick_with_moving_frames(
        Stiffness::Constant {
            kp: 100.0,
            kv: 20.0,
        },
        false,
    );
}

#[test]
fn tick_with_every_frame_moving_does_not_allocate_with_variable_stiffness() {
    tick_with_moving_frames(
        Stiffness::Variable {
            kp_min: 20.0,
            kp_max: 400.0,
        },
        false,
    );
}

/// With orientation (docs/method.md, item 12): the manifold's product, GMR, the rotational
/// gains, the orientation's relevance and the spring, every frame moving, both gains.
#[test]
fn the_oriented_tick_with_every_frame_moving_does_not_allocate() {
    for stiffness in [
        Stiffness::Constant {
            kp: 100.0,
            kv: 20.0,
        },
        Stiffness::Variable {
            kp_min: 20.0,
            kp_max: 400.0,
        },
    ] {
        tick_with_moving_frames(stiffness, true);
    }
}
