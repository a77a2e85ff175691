//! What the arms' `Plant::step` allocates per period: nothing. The real plant, in-process,
//! driven through commanded, held and pushed periods (and a fault) under a global allocator
//! that counts on this thread once armed. MuJoCo's own arena is allocated with its data, at
//! construction; the recorder's snapshot is written too (`--record`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use skillspring_joint_sim::plant::{Drive, PeriodInput, Plant};
use skillspring_mujoco::plant::{ArmsConfig, MujocoArms};
use skillspring_mujoco::scene::{test_assets, SceneConfig};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn counted() -> bool {
    ARMED.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_period_of_the_arms_allocates_nothing() {
    let mut plant = MujocoArms::new(&ArmsConfig {
        scene: SceneConfig {
            assets: test_assets(),
            base_offset: [0.0; 3],
            payload: [0.3, 0.0],
        },
        start: [[0.35, -0.25, -0.1], [0.35, 0.25, -0.1]],
        orientation: [None, Some([0.0, 0.0, 0.0, 1.0])],
        teach: false,
        hold_damping: 20.0,
        apparent_mass: Some(1.0),
        dt: 1e-3,
    })
    .unwrap();
    let dir = std::env::temp_dir().join(format!("skillspring-mujoco-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    plant.record_to(&dir.join("run.jsonl")).unwrap();
    let wrists = [[0.0, 0.0, 0.0, 1.0]; 2];
    let hold = Drive::Hold { damping: 20.0 };
    let periods = 3000;
    let mut held = 0;
    ARMED.with(|a| a.set(true));
    let t = Instant::now();
    for k in 0..periods {
        // Commanded back and forth, held, pushed, a command beyond the torque limits.
        let drives = match k / 500 {
            0 | 2 => [Drive::Commanded([0.4, 0.0, -0.2]), hold],
            1 => [
                Drive::Commanded([-0.4, 0.1, 0.2]),
                Drive::Commanded([0.0, 0.3, 0.0]),
            ],
            3 => [hold, Drive::Commanded([0.0, 0.0, 150.0])],
            _ => [hold; 2],
        };
        let forces = if k % 300 < 50 {
            [[0.0, 4.0, 0.0], [0.0, -3.0, 1.0]]
        } else {
            [[0.0; 3]; 2]
        };
        let clamped = plant.step(PeriodInput {
            drives: &drives,
            forces: &forces,
            wrists: &wrists,
            dt: 1e-3,
        });
        held += clamped.any() as u64;
        for e in 0..2 {
            let _ = plant.measured(e);
        }
    }
    // A diverged state: the fault's path too.
    plant.sim_mut().qvel_mut()[2] = f64::NAN;
    for _ in 0..10 {
        plant.step(PeriodInput {
            drives: &[hold; 2],
            forces: &[[0.0; 3]; 2],
            wrists: &wrists,
            dt: 1e-3,
        });
    }
    let elapsed = t.elapsed();
    ARMED.with(|a| a.set(false));
    let allocations = ALLOCATIONS.load(Ordering::Relaxed);
    println!(
        "{} periods, {:.1} us each, {held} clamped: {allocations} allocations",
        periods + 10,
        elapsed.as_secs_f64() * 1e6 / (periods + 10) as f64
    );
    assert!(plant.fault().is_some(), "the NaN faulted the plant");
    assert!(held > 0, "the command beyond the limits was clamped");
    assert_eq!(allocations, 0);
    drop(plant);
    let _ = std::fs::remove_dir_all(&dir);
}
