//! What the control loop allocates per period: the real `control::run` on its own thread with
//! iceoryx2, commanded by this test through the blackboard and pushed through the queue and a
//! script, writing the pose snapshot every period, under a global allocator that counts on the
//! loop thread only once armed.
//!
//! The loop's own code allocates nothing; iceoryx2 0.10's publisher allocates (and frees) one
//! small shared-state object per loaned sample, i.e. per published state. The test pins that
//! number, so that any allocation the loop adds shows up.

mod support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use skillspring_joint_sim::config::{Args, Settings};
use skillspring_joint_sim::control::{self, Inputs};
use skillspring_joint_sim::plant::PointMasses;
use skillspring_joint_sim::ports::{self, RobotPorts};
use skillspring_joint_sim::pose::PoseSnapshot;
use skillspring_joint_sim::push::{Push, PushQueue};
use skillspring_joint_sim::stats::LoopStatus;
use support::alloc::{self, Counting};
use support::{per_test, Peer};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_loop_allocates_only_iceoryx2s_per_sample_state() {
    let (prefix, robot, dir) = per_test("alloc");
    let script = dir.join("pushes.json");
    // Scripted pushes inside the counted window.
    let entries: Vec<String> = (0..20)
        .map(|i| {
            format!(
                r#"{{"t": {}, "effector": {}, "force": [1, 0, 0], "duration": 0.02}}"#,
                0.5 + 0.02 * i as f64,
                i % 2
            )
        })
        .collect();
    std::fs::write(&script, format!("[{}]", entries.join(","))).unwrap();
    let settings = Settings::from_args(
        Args::try_parse_from([
            "skillspring-joint-sim",
            "--robot",
            &robot,
            "--iox-prefix",
            &prefix,
            "--effectors",
            "2",
            "--watchdog",
            "50",
            "--script",
            script.to_str().unwrap(),
        ])
        .unwrap(),
    )
    .unwrap();

    let stop = Arc::new(AtomicBool::new(false));
    let pushes = Arc::new(PushQueue::default());
    let status = Arc::new(LoopStatus::default());
    let loop_thread = {
        let (stop, pushes, status) = (Arc::clone(&stop), Arc::clone(&pushes), Arc::clone(&status));
        let settings = settings.clone();
        std::thread::spawn(move || {
            let config = ports::config(settings.iox_prefix.as_deref()).unwrap();
            let mut ports = RobotPorts::open(&config, &settings.robot, settings.effectors).unwrap();
            let reattach = [AtomicBool::new(false), AtomicBool::new(false)];
            let poses = PoseSnapshot::default();
            alloc::count_this_thread();
            let inputs = Inputs {
                stop: &stop,
                pushes: &pushes,
                status: &status,
                reattach: &reattach,
                poses: &poses,
            };
            let mut plant = PointMasses::at_rest(&settings.start, settings.mass);
            control::run(&settings, &mut plant, &mut ports, inputs)
        })
    };

    // The reproducer: answers every state with an acceleration.
    let mut peer = Peer::new(&prefix, &robot, true);
    peer.open_commands(Duration::from_secs(10)).unwrap();
    peer.wait_for(Duration::from_secs(10), |_| true)
        .expect("a first state");
    peer.reproduce_for(Duration::from_millis(300), [0.1, 0.0, -0.1]);

    let periods_before = LoopStatus::load(&status.periods);
    alloc::arm(true);
    let armed_at = Instant::now();
    let mut queued = 0;
    while armed_at.elapsed() < Duration::from_millis(800) {
        // A push from "zenoh" every 50 ms, the script's pushes meanwhile.
        if armed_at.elapsed() > Duration::from_millis(50 * queued) {
            let _ = pushes.offer(Push {
                effector: 1,
                force: [0.0, 2.0, 0.0],
                duration: 0.01,
            });
            queued += 1;
        }
        peer.reproduce_for(Duration::from_millis(10), [0.1, 0.0, -0.1]);
    }
    alloc::arm(false);
    let periods = LoopStatus::load(&status.periods) - periods_before;
    stop.store(true, Ordering::Relaxed);
    let stats = loop_thread.join().unwrap();

    let (allocations, frees) = alloc::counts();
    println!(
        "{periods} counted periods: {allocations} allocations, {frees} frees; {} commands, {} pushes",
        stats.counts.commands_received, stats.counts.pushes
    );
    assert!(periods > 200, "only {periods} periods while counting");
    assert!(stats.counts.pushes >= 30, "{stats:?}");
    assert!(stats.counts.commands_received > 200, "{stats:?}");
    // One allocation per published state (iceoryx2's sample bookkeeping), give or take the
    // state being published when counting started or stopped.
    assert!(
        allocations.abs_diff(periods) <= 2 && frees.abs_diff(periods) <= 2,
        "{allocations} allocations and {frees} frees in {periods} periods"
    );
}
