//! The C header `proto/include/skillspring_shm.h` has the layout of the Rust shared-memory types:
//! a C program compiled here prints every size and field offset, compared with Rust's.
#![cfg(feature = "shm")]

use std::mem::{offset_of, size_of};
use std::path::PathBuf;
use std::process::Command as Process;

use skillspring_proto::shm::*;
use skillspring_test_support::skip_or_fail;

/// One line the C program prints, `NAME VALUE`: the C expression it prints (with its printf
/// conversion) and what Rust says the value is.
struct Row {
    name: String,
    c: String,
    conversion: &'static str,
    rust: usize,
}

/// `sizeof(skillspring_<c>)`, then the offset of each field as `<c>.<field>`, for the Rust type
/// `$t` laid out as the C struct `skillspring_<c>`.
macro_rules! layout {
    ($c:literal, $t:ty, [$($field:ident),*]) => {{
        let c = concat!("skillspring_", $c);
        let size = format!("sizeof({c})");
        let mut rows = vec![Row { name: size.clone(), c: size, conversion: "%zu", rust: size_of::<$t>() }];
        $(rows.push(Row {
            name: format!("{}.{}", $c, stringify!($field)),
            c: format!("offsetof({c}, {})", stringify!($field)),
            conversion: "%zu",
            rust: offset_of!($t, $field),
        });)*
        rows
    }};
}

/// Every size, offset and constant checked, in the order the C program prints them.
fn rows() -> Vec<Row> {
    let mut rows = layout!(
        "effector_state",
        EffectorState,
        [position, orientation, velocity, angular_velocity]
    );
    rows.extend(layout!(
        "robot_state",
        RobotState,
        [
            layout,
            effector_count,
            flags,
            reserved,
            seq,
            timestamp_ns,
            effectors
        ]
    ));
    rows.extend(layout!(
        "effector_command",
        EffectorCommand,
        [
            acceleration,
            attractor,
            stiffness,
            damping,
            angular_acceleration,
            orientation_attractor,
            orientation_stiffness,
            orientation_damping
        ]
    ));
    rows.extend(layout!(
        "command",
        Command,
        [
            layout,
            effector_count,
            flags,
            reserved,
            seq,
            state_seq,
            state_timestamp_ns,
            sent_ns,
            effectors
        ]
    ));
    // The header's constants, each printed with its C type's conversion.
    let constants = [
        ("SKILLSPRING_MAX_EFFECTORS", "%d", MAX_EFFECTORS),
        ("SKILLSPRING_STATE_HOLDING", "%u", STATE_HOLDING as usize),
        ("SKILLSPRING_STATE_LIMITED", "%u", STATE_LIMITED as usize),
        ("SKILLSPRING_COMMAND_ACTIVE", "%u", COMMAND_ACTIVE as usize),
        (
            "SKILLSPRING_COMMAND_STALE_FRAME",
            "%u",
            COMMAND_STALE_FRAME as usize,
        ),
        ("SKILLSPRING_COMMAND_HOLD", "%u", COMMAND_HOLD as usize),
        (
            "SKILLSPRING_COMMAND_ORIENTATION",
            "%u",
            COMMAND_ORIENTATION as usize,
        ),
        ("SKILLSPRING_SHM_LAYOUT", "%u", SHM_LAYOUT as usize),
    ];
    rows.extend(constants.map(|(name, conversion, rust)| Row {
        name: name.to_string(),
        c: name.to_string(),
        conversion,
        rust,
    }));
    // Each effector's held bit, the header's macro against `state_held`.
    rows.extend((0..MAX_EFFECTORS).map(|e| Row {
        name: format!("SKILLSPRING_STATE_HELD({e})"),
        c: format!("SKILLSPRING_STATE_HELD({e})"),
        conversion: "%u",
        rust: state_held(e) as usize,
    }));
    rows
}

/// The C program that prints `rows` from the header, one `printf` each.
fn program(rows: &[Row]) -> String {
    let prints: String = rows
        .iter()
        .map(|r| format!("    printf(\"{} {}\\n\", {});\n", r.name, r.conversion, r.c))
        .collect();
    format!(
        "#include <stdio.h>\n#include <stddef.h>\n#include \"skillspring_shm.h\"\n\
         int main(void) {{\n{prints}    return 0;\n}}\n"
    )
}

#[test]
fn c_header_layout_matches_rust() {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    if Process::new(&cc).arg("--version").output().is_err() {
        skip_or_fail(&format!(
            "no C compiler ({cc}) to check the header with (deploy/test.sh installs gcc as root)"
        ));
        return;
    }
    let dir = std::env::temp_dir().join(format!("skillspring-shm-layout-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("layout.c");
    let rows = rows();
    std::fs::write(&src, program(&rows)).unwrap();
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
    let rust: Vec<(String, usize)> = rows.into_iter().map(|r| (r.name, r.rust)).collect();
    assert_eq!(c, rust);
}

/// The header's type names are the ones iceoryx2 compares: the Rust types' `type_name`.
#[test]
fn c_header_type_names_match_rust() {
    use iceoryx2::prelude::ZeroCopySend;
    let header = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include/skillspring_shm.h"),
    )
    .unwrap();
    let defined = |name: &str| -> String {
        let line = header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("#define {name} ")))
            .unwrap_or_else(|| panic!("{name} is not defined"));
        line.trim().trim_matches('"').to_string()
    };
    // SAFETY (iceoryx2's `unsafe fn`): the names are the derive's string literals.
    let (state, command) = unsafe {
        (
            <RobotState as ZeroCopySend>::type_name(),
            <Command as ZeroCopySend>::type_name(),
        )
    };
    assert_eq!(defined("SKILLSPRING_STATE_TYPE_NAME"), state);
    assert_eq!(defined("SKILLSPRING_COMMAND_TYPE_NAME"), command);
}
