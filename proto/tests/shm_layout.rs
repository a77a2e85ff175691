//! The C header `proto/include/skillspring_shm.h` has the layout of the Rust shared-memory types:
//! a C program compiled here prints every size and field offset, compared with Rust's.
#![cfg(feature = "shm")]

use std::mem::{offset_of, size_of};
use std::path::PathBuf;
use std::process::Command as Process;

use skillspring_proto::shm::*;

/// `sizeof(skillspring_<c>)`, then the offset of each field as `<c>.<field>`, for the Rust type
/// `$t` laid out as the C struct `skillspring_<c>`.
macro_rules! layout {
    ($c:literal, $t:ty, [$($field:ident),*]) => {{
        let mut rows = vec![(format!("sizeof(skillspring_{})", $c), size_of::<$t>())];
        $(rows.push((format!("{}.{}", $c, stringify!($field)), offset_of!($t, $field)));)*
        rows
    }};
}

/// What the C program prints, in its order, from the Rust types and constants.
fn rust_layout() -> Vec<(String, usize)> {
    let mut rows = layout!(
        "effector_state",
        EffectorState,
        [position, orientation, velocity]
    );
    rows.extend(layout!(
        "robot_state",
        RobotState,
        [seq, timestamp_ns, effector_count, flags, effectors]
    ));
    rows.extend(layout!(
        "effector_command",
        EffectorCommand,
        [acceleration, attractor, stiffness, damping]
    ));
    rows.extend(layout!(
        "command",
        Command,
        [
            seq,
            state_seq,
            state_timestamp_ns,
            sent_ns,
            effector_count,
            flags,
            effectors
        ]
    ));
    let constants = [
        ("SKILLSPRING_MAX_EFFECTORS", MAX_EFFECTORS),
        ("SKILLSPRING_STATE_HOLDING", STATE_HOLDING as usize),
        ("SKILLSPRING_STATE_LIMITED", STATE_LIMITED as usize),
        ("SKILLSPRING_COMMAND_ACTIVE", COMMAND_ACTIVE as usize),
        (
            "SKILLSPRING_COMMAND_STALE_FRAME",
            COMMAND_STALE_FRAME as usize,
        ),
        ("SKILLSPRING_COMMAND_HOLD", COMMAND_HOLD as usize),
    ];
    rows.extend(constants.map(|(name, value)| (name.to_string(), value)));
    rows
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
