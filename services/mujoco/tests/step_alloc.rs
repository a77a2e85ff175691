//! What the arms' `Plant::step` allocates per period: nothing. The real plant, in-process,
//! driven through commanded, held and pushed periods (and a fault) under a global allocator
//! that counts on this thread once armed. MuJoCo's own arena is allocated with its data, at
//! construction; the recorder's snapshot is written too (`--record`).

// joint-sim's counting allocator, one home for both crates' allocation tests.
#[path = "../../joint-sim/tests/support/alloc.rs"]
mod alloc;

use std::time::Instant;

use alloc::Counting;
use skillspring_joint_sim::plant::{Drive, PeriodInput, Plant};
use skillspring_joint_sim::spin::Turn;

/// No orientation commanded: the wrists follow their targets (`wrists`).
const FREE: Turn = Turn::Free { damping: 20.0 };
use skillspring_mujoco::plant::{ArmsConfig, MujocoArms};
use skillspring_mujoco::scene::{test_assets, SceneConfig};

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
    alloc::count_this_thread();
    alloc::arm(true);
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
            turns: &[FREE; 2],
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
            turns: &[FREE; 2],
            forces: &[[0.0; 3]; 2],
            wrists: &wrists,
            dt: 1e-3,
        });
    }
    let elapsed = t.elapsed();
    alloc::arm(false);
    let (allocations, frees) = alloc::counts();
    println!(
        "{} periods, {:.1} us each, {held} clamped: {allocations} allocations, {frees} frees",
        periods + 10,
        elapsed.as_secs_f64() * 1e6 / (periods + 10) as f64
    );
    assert!(plant.fault().is_some(), "the NaN faulted the plant");
    assert!(held > 0, "the command beyond the limits was clamped");
    assert_eq!((allocations, frees), (0, 0));
    drop(plant);
    let _ = std::fs::remove_dir_all(&dir);
}
