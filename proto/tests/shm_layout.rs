//! The C header `proto/include/skillspring_shm.h` has the layout of the Rust shared-memory types:
//! a C program compiled here prints every size and field offset, compared with Rust's.
#![cfg(feature = "shm")]

use std::mem::{offset_of, size_of};
use std::path::PathBuf;
use std::process::Command as Process;

use skillspring_proto::shm::*;

fn rust_layout() -> Vec<(String, usize)> {
    vec![
        (
            "sizeof(skillspring_effector_state)".into(),
            size_of::<EffectorState>(),
        ),
        (
            "effector_state.position".into(),
            offset_of!(EffectorState, position),
        ),
        (
            "effector_state.orientation".into(),
            offset_of!(EffectorState, orientation),
        ),
        (
            "effector_state.velocity".into(),
            offset_of!(EffectorState, velocity),
        ),
        (
            "sizeof(skillspring_robot_state)".into(),
            size_of::<RobotState>(),
        ),
        ("robot_state.seq".into(), offset_of!(RobotState, seq)),
        (
            "robot_state.timestamp_ns".into(),
            offset_of!(RobotState, timestamp_ns),
        ),
        (
            "robot_state.effector_count".into(),
            offset_of!(RobotState, effector_count),
        ),
        ("robot_state.flags".into(), offset_of!(RobotState, flags)),
        (
            "robot_state.effectors".into(),
            offset_of!(RobotState, effectors),
        ),
        (
            "sizeof(skillspring_effector_command)".into(),
            size_of::<EffectorCommand>(),
        ),
        (
            "effector_command.acceleration".into(),
            offset_of!(EffectorCommand, acceleration),
        ),
        (
            "effector_command.attractor".into(),
            offset_of!(EffectorCommand, attractor),
        ),
        (
            "effector_command.stiffness".into(),
            offset_of!(EffectorCommand, stiffness),
        ),
        (
            "effector_command.damping".into(),
            offset_of!(EffectorCommand, damping),
        ),
        ("sizeof(skillspring_command)".into(), size_of::<Command>()),
        ("command.seq".into(), offset_of!(Command, seq)),
        ("command.state_seq".into(), offset_of!(Command, state_seq)),
        (
            "command.state_timestamp_ns".into(),
            offset_of!(Command, state_timestamp_ns),
        ),
        ("command.sent_ns".into(), offset_of!(Command, sent_ns)),
        (
            "command.effector_count".into(),
            offset_of!(Command, effector_count),
        ),
        ("command.flags".into(), offset_of!(Command, flags)),
        ("command.effectors".into(), offset_of!(Command, effectors)),
        ("SKILLSPRING_MAX_EFFECTORS".into(), MAX_EFFECTORS),
        ("SKILLSPRING_STATE_HOLDING".into(), STATE_HOLDING as usize),
        ("SKILLSPRING_STATE_LIMITED".into(), STATE_LIMITED as usize),
        ("SKILLSPRING_COMMAND_ACTIVE".into(), COMMAND_ACTIVE as usize),
        (
            "SKILLSPRING_COMMAND_STALE_FRAME".into(),
            COMMAND_STALE_FRAME as usize,
        ),
        ("SKILLSPRING_COMMAND_HOLD".into(), COMMAND_HOLD as usize),
    ]
}

const PROGRAM: &str = r#"
#include <stdio.h>
#include <stddef.h>
#include "skillspring_shm.h"
#define OFF(t, name, f) printf(name " %zu\n", offsetof(t, f))
int main(void) {
    printf("sizeof(skillspring_effector_state) %zu\n", sizeof(skillspring_effector_state));
    OFF(skillspring_effector_state, "effector_state.position", position);
    OFF(skillspring_effector_state, "effector_state.orientation", orientation);
    OFF(skillspring_effector_state, "effector_state.velocity", velocity);
    printf("sizeof(skillspring_robot_state) %zu\n", sizeof(skillspring_robot_state));
    OFF(skillspring_robot_state, "robot_state.seq", seq);
    OFF(skillspring_robot_state, "robot_state.timestamp_ns", timestamp_ns);
    OFF(skillspring_robot_state, "robot_state.effector_count", effector_count);
    OFF(skillspring_robot_state, "robot_state.flags", flags);
    OFF(skillspring_robot_state, "robot_state.effectors", effectors);
    printf("sizeof(skillspring_effector_command) %zu\n", sizeof(skillspring_effector_command));
    OFF(skillspring_effector_command, "effector_command.acceleration", acceleration);
    OFF(skillspring_effector_command, "effector_command.attractor", attractor);
    OFF(skillspring_effector_command, "effector_command.stiffness", stiffness);
    OFF(skillspring_effector_command, "effector_command.damping", damping);
    printf("sizeof(skillspring_command) %zu\n", sizeof(skillspring_command));
    OFF(skillspring_command, "command.seq", seq);
    OFF(skillspring_command, "command.state_seq", state_seq);
    OFF(skillspring_command, "command.state_timestamp_ns", state_timestamp_ns);
    OFF(skillspring_command, "command.sent_ns", sent_ns);
    OFF(skillspring_command, "command.effector_count", effector_count);
    OFF(skillspring_command, "command.flags", flags);
    OFF(skillspring_command, "command.effectors", effectors);
    printf("SKILLSPRING_MAX_EFFECTORS %d\n", SKILLSPRING_MAX_EFFECTORS);
    printf("SKILLSPRING_STATE_HOLDING %u\n", SKILLSPRING_STATE_HOLDING);
    printf("SKILLSPRING_STATE_LIMITED %u\n", SKILLSPRING_STATE_LIMITED);
    printf("SKILLSPRING_COMMAND_ACTIVE %u\n", SKILLSPRING_COMMAND_ACTIVE);
    printf("SKILLSPRING_COMMAND_STALE_FRAME %u\n", SKILLSPRING_COMMAND_STALE_FRAME);
    printf("SKILLSPRING_COMMAND_HOLD %u\n", SKILLSPRING_COMMAND_HOLD);
    return 0;
}
"#;

#[test]
fn c_header_layout_matches_rust() {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    if Process::new(&cc).arg("--version").output().is_err() {
        println!("skipped: no C compiler ({cc}) to check the header with");
        return;
    }
    let dir = std::env::temp_dir().join(format!("skillspring-shm-layout-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("layout.c");
    std::fs::write(&src, PROGRAM).unwrap();
    let include = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include");
    let exe = dir.join("layout");
    let out = Process::new(&cc)
        .args(["-std=c11", "-Wall", "-Werror", "-I"])
        .arg(&include)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the header does not compile: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed = String::from_utf8(Process::new(&exe).output().unwrap().stdout).unwrap();
    let c: Vec<(String, usize)> = printed
        .lines()
        .map(|l| {
            let (name, v) = l.rsplit_once(' ').unwrap();
            (name.to_string(), v.parse().unwrap())
        })
        .collect();
    assert_eq!(c, rust_layout());
}
