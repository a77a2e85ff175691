//! A minimal joint-control process on the shared-memory contract alone (`skillspring_proto::shm`,
//! iceoryx2), the starting point for a real robot's driver: every 1 ms it publishes the state,
//! wakes the reproducer and applies the newest command if it answers one of the last 3 states
//! and is active, else brakes to rest. Here the robot is one simulated point mass; REAL ROBOT
//! comments say where a real one's I/O goes.
//! `joint-controller --robot arm1 --seconds 10` (beside `skillspring-reproducer --robot arm1`)
use std::time::{Duration, Instant};

use clap::Parser;
use iceoryx2::prelude::*;
use skillspring_proto::shm::*;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "arm1")]
    robot: String,
    /// iceoryx2 resource prefix; the reproducer's `--iox-prefix` must be the same.
    #[arg(long)]
    iox_prefix: Option<String>,
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let mut config = iceoryx2::config::Config::default();
    if let Some(prefix) = &args.iox_prefix {
        config.global.prefix = FileName::new(prefix.as_bytes())?;
    }
    let node: Node<ipc::Service> = NodeBuilder::new().config(&config).create()?;
    // The robot's services, opened or created: the reproducer may start first.
    let names = ShmServices::for_robot(&args.robot);
    let state = state_service(&node, &args.robot)?; // refuses a reproducer of another layout
    let publisher = state.publisher_builder().create()?;
    let ready = node.service_builder(&ServiceName::new(&names.state_ready)?);
    let ready = ready.event().open_or_create()?;
    let notifier = ready.notifier_builder().create()?;
    let board = command_board(&node, &args.robot, 0)?; // one arm: effector 0's board
    let reader = board.reader_builder().create()?;
    let entries = command_entries(&reader)?; // all slots: the newest command wins

    let (dt, periods) = (1e-3, (args.seconds * 1000.0) as u64);
    let mut s = RobotState::default();
    (s.effector_count, s.effectors[0].orientation) = (1, [0.0, 0.0, 0.0, 1.0]);
    let mut recent = [(u64::MAX, 0); 3]; // (seq, timestamp_ns) of the last 3 states
    let (start, mut active, mut held) = (Instant::now(), 0, 0);
    for seq in 0..periods {
        let (now, next) = (Instant::now(), start + Duration::from_millis(seq + 1));
        if node.wait(next.saturating_duration_since(now)).is_err() {
            break; // SIGINT or SIGTERM
        }
        let c = newest_command(&entries);
        let fresh = recent.contains(&(c.state_seq, c.state_timestamp_ns));
        let drive = fresh && c.flags & COMMAND_ACTIVE != 0 && c.flags & COMMAND_HOLD == 0;
        active += drive as u64;
        held += !drive as u64;
        // REAL ROBOT: send `a` (or the attractor and gains of `c`) to the drives, limited; with
        // COMMAND_ORIENTATION also its angular_acceleration (the orientation spring's).
        let e = &mut s.effectors[0];
        for (r, ac) in c.effectors[0].acceleration.into_iter().enumerate() {
            let a = if drive { ac } else { -20.0 * e.velocity[r] };
            e.velocity[r] += a * dt;
            e.position[r] += e.velocity[r] * dt;
        }
        // REAL ROBOT: read the measured position, velocity, orientation and angular velocity.
        (s.seq, s.timestamp_ns) = (seq, monotonic_ns());
        s.flags = if drive {
            0
        } else {
            STATE_HOLDING | state_held(0)
        };
        recent[seq as usize % 3] = (seq, s.timestamp_ns);
        publisher.loan_uninit()?.write_payload(s).send()?;
        notifier.notify()?;
        if (seq + 1) % 1000 == 0 {
            let (x, t) = (s.effectors[0].position, (seq + 1) / 1000);
            println!("t={t}s x={x:.3?} active={active} held={held}");
        }
    }
    let periods = active + held; // fewer than asked after a signal
    println!("done: {periods} periods, active={active} held={held}");
    Ok(())
}
