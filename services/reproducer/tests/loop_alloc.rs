//! The real-time loop allocates nothing: the real `rt::run` thread with iceoryx2, driven by this
//! test acting as the joint side, under a counting global allocator that counts only on the
//! loop thread once armed. During the counted ticks every streamed frame moves before every
//! tick (the product of Gaussians is redone each time), an effector frame follows the state,
//! a new model is handed over, and three states with a NaN position make the tick fail (each
//! answered with a counted `COMMAND_HOLD`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::prelude::*;
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::lifecycle::{OnStale, ReproducerState};
use skillspring_proto::shm::*;
use skillspring_proto::wire::{ModelMessage, WireModel};
use skillspring_reproducer::core::{CoreConfig, Run, Shared};
use skillspring_reproducer::handover::POSE_WORDS;
use skillspring_reproducer::prepare::{prepare, Binding, Slots};
use skillspring_reproducer::rt::{self, iox_config, LoopConfig};

struct Counting;
static ARMED: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static LOOP_THREAD: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if ARMED.load(Ordering::Relaxed) && LOOP_THREAD.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count();
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn model_message(version: u64, k: usize) -> ModelMessage {
    let demos = reach_demos(&ReachTask {
        dim: 3,
        demos: 5,
        ..ReachTask::default()
    });
    let model = skillspring_model::train::train(
        &demos,
        &skillspring_proto::TrainingSettings::with_components(k),
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    ModelMessage {
        skill: "reach".into(),
        version,
        model: WireModel::from_model_file(&model.to_file()).unwrap(),
    }
}

#[test]
fn the_loop_thread_does_not_allocate() {
    let prefix = format!("skltest{}_", std::process::id());
    let robot = "alloc-test";
    let shared = Arc::new(Shared::default());
    let bindings: HashMap<String, Binding> =
        [("distractor".to_string(), Binding::Effector(0))].into();
    let mut slots = Slots::default();
    let first = prepare(&model_message(1, 6), &bindings, &mut slots, None, None).unwrap();
    let second = prepare(&model_message(2, 5), &bindings, &mut slots, None, None).unwrap();
    assert!(shared.models.put(Box::new(first)).is_none());
    shared.inputs.set(Run::Start);

    let config = LoopConfig {
        robot: robot.into(),
        iox_prefix: Some(prefix.clone()),
        spin: false,
        core: CoreConfig {
            effector: 0,
            period_ns: 1_000_000,
            max_frame_age_ns: 1_000_000_000,
            telemetry_every: 10,
            on_stale: OnStale::Hold,
        },
    };
    let s = Arc::clone(&shared);
    let loop_thread = std::thread::spawn(move || {
        rt::run(s, config, || LOOP_THREAD.with(|f| f.set(true)), |_| {})
    });

    // The joint side.
    let node = NodeBuilder::new()
        .config(&iox_config(Some(&prefix)).unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let names = ShmServices::for_robot(robot);
    let state = node
        .service_builder(&ServiceName::new(&names.state).unwrap())
        .publish_subscribe::<RobotState>()
        .open_or_create()
        .unwrap();
    let board = command_board(&node, robot, 0).unwrap();
    let event = node
        .service_builder(&ServiceName::new(&names.state_ready).unwrap())
        .event()
        .open_or_create()
        .unwrap();
    let publisher = state.publisher_builder().create().unwrap();
    let reader = board.reader_builder().create().unwrap();
    let entries = command_entries(&reader).unwrap();
    let mut last_cmd = u64::MAX;
    let notifier = event.notifier_builder().create().unwrap();

    let mut answered = 0;
    let mut active = 0;
    // States the model cannot be evaluated at, and the holds that answered them.
    let failing = 900..903u64;
    let mut holds = 0;
    let mut second = Some(Box::new(second));
    // The lifecycle's holds, in the armed ticks too: stale frames (HoldingStale) and fresh
    // again, an operator's Stop and Start, a SelectSkill that drops the model (Idle).
    let stale = 1000..1100u64;
    let (mut states, mut versions) = (Vec::new(), Vec::new());
    for seq in 0..1500u64 {
        if seq == 300 {
            ARMED.store(true, Ordering::Relaxed);
        }
        if seq == 700 {
            assert!(shared.models.put(second.take().unwrap()).is_none());
        }
        // Streamed frames move before every tick.
        for slot in 0..2 {
            let mut w = [0.0; POSE_WORDS];
            w[..9].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
            w[9] = 0.5 * slot as f64 + 1e-6 * seq as f64;
            // Captured 2 s ago while `stale`: older than the 1 s the loop allows.
            let age = if stale.contains(&seq) { 2e9 } else { 0.0 };
            w[12] = monotonic_ns() as f64 - age;
            shared.poses[slot].write(&w);
        }
        match seq {
            1200 => shared.inputs.set(Run::Stop),
            1300 => shared.inputs.set(Run::Start),
            1400 => drop(shared.inputs.select()),
            _ => {}
        }
        let mut st = RobotState {
            seq,
            timestamp_ns: monotonic_ns(),
            effector_count: 1,
            ..Default::default()
        };
        st.effectors[0].position = [0.01 * (seq % 7) as f64, 0.0, 0.0];
        if failing.contains(&seq) {
            st.effectors[0].position[0] = f64::NAN;
        }
        st.effectors[0].orientation = [
            0.0,
            0.0,
            (seq as f64 * 1e-3).sin(),
            (seq as f64 * 1e-3).cos(),
        ];
        publisher.send_copy(st).unwrap();
        notifier.notify().unwrap();
        std::thread::sleep(Duration::from_micros(800));
        let c = newest_command(&entries);
        if c.seq != last_cmd && c.state_seq == seq {
            last_cmd = c.seq;
            let state = shared.status.read().state;
            if !states.contains(&state) {
                states.push(state);
            }
            let version = shared.status.read().version;
            if versions.last() != Some(&version) {
                versions.push(version);
            }
            answered += 1;
            if c.flags & COMMAND_ACTIVE != 0
                && c.effectors[0].acceleration.iter().all(|a| a.is_finite())
            {
                active += 1;
            }
            if c.flags == COMMAND_HOLD && failing.contains(&seq) {
                holds += 1;
            }
        }
        // The non-loop side frees what the loop handed back.
        drop(shared.retired.take());
    }
    ARMED.store(false, Ordering::Relaxed);
    shared.inputs.shut_down();
    let stats = loop_thread.join().unwrap().unwrap();
    println!("loop: {} ticks, {answered} commands received ({active} active); latency p50 {} us, p99 {} us; tick p50 {} us", stats.ticks, stats.latency_p50_us, stats.latency_p99_us, stats.tick_p50_us);
    assert!(
        answered > 1000 && active > 1000,
        "the loop answered {answered} of 1500 states ({active} active)"
    );
    use ReproducerState::*;
    for s in [Running, HoldingStale, Stopped, Idle] {
        assert!(states.contains(&s), "{s} never seen: {states:?}");
    }
    // (Version 0 first if the first state was answered before the model was taken.)
    assert_eq!(
        versions.strip_prefix(&[0]).unwrap_or(&versions),
        [1, 2, 0],
        "the second model was swapped in, then dropped by the skill switch"
    );
    assert_eq!(
        shared.status.read().tick_errors,
        3,
        "the NaN states failed their ticks"
    );
    // A hold answered each one (allowing for a state whose answer this side missed).
    assert!(holds >= 2, "{holds} of 3 failed ticks answered with a hold");
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "the loop thread allocated or freed during 900 armed ticks"
    );
}

#[test]
fn the_counter_sees_allocations_on_the_loop_thread() {
    // The same counter, on a thread marked like the loop: it must see an allocation.
    std::thread::spawn(|| {
        LOOP_THREAD.with(|f| f.set(true));
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        ARMED.store(true, Ordering::Relaxed);
        let v: Vec<u8> = Vec::with_capacity(8);
        ARMED.store(false, Ordering::Relaxed);
        drop(v);
        assert!(ALLOCATIONS.load(Ordering::Relaxed) > before);
        ALLOCATIONS.store(before, Ordering::Relaxed);
    })
    .join()
    .unwrap();
}
