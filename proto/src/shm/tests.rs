use super::*;
use iceoryx2::port::writer::EntryHandleMutError;
use iceoryx2::prelude::*;
use std::sync::atomic::Ordering;
use std::time::Duration;

fn node(test: &str) -> Node<ipc::Service> {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix =
        FileName::new(format!("sspt{}{test}_", std::process::id()).as_bytes()).unwrap();
    NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap()
}

#[test]
fn a_dead_writers_claim_is_released_and_its_slot_taken_back() {
    let node = node("release");
    let board = command_board(&node, "claims", 0).unwrap();
    let writer = open_command_writer(&board, Duration::from_secs(1)).unwrap();
    let reader = board.reader_builder().create().unwrap();
    let entries = command_entries(&reader).unwrap();
    assert_eq!(release_dead_claims(&board, &writer), Ok(0));
    let entry = acquire_command_entry(&board, &writer).unwrap();
    assert_eq!(entry.entry_id(), entries[0].entry_id());
    entry.update_with_copy(Command {
        seq: 7,
        sent_ns: 42,
        ..Default::default()
    });
    drop(entry);

    // A writer SIGKILLed while it claimed entry 0 leaves the claim flag down. Lowering it
    // through the header found as `release_dead_claims` finds it makes iceoryx2's own API
    // refuse the claim: the layout is iceoryx2's.
    {
        let probe = writer.entry::<Command>(&1).unwrap();
        let located = Entries::locate(&board, probe).unwrap();
        let header = located.header(COMMAND_KEY).unwrap();
        assert!(header.has_producer.load(Ordering::Acquire));
        header.has_producer.store(false, Ordering::Release);
    }
    assert!(matches!(
        writer.entry::<Command>(&COMMAND_KEY),
        Err(EntryHandleMutError::HandleAlreadyExists)
    ));
    assert_eq!(release_dead_claims(&board, &writer), Ok(1));
    let entry = acquire_command_entry(&board, &writer).unwrap();
    assert_eq!(entry.entry_id(), entries[0].entry_id());
    // The dead writer's last command is still there, and the probe's default is not newer.
    assert_eq!(newest_command(&entries).seq, 7);
    entry.update_with_copy(Command {
        seq: 8,
        sent_ns: 43,
        ..Default::default()
    });
    assert_eq!(newest_command(&entries).seq, 8);
}

#[test]
fn when_every_slot_is_claimed_the_error_names_the_fix() {
    let node = node("full");
    let board = command_board(&node, "claims", 0).unwrap();
    let writer = open_command_writer(&board, Duration::from_secs(1)).unwrap();
    let held: Vec<_> = (0..COMMAND_SLOTS)
        .map(|key| writer.entry::<Command>(&key).unwrap())
        .collect();
    let err = match acquire_command_entry(&board, &writer) {
        Ok(_) => panic!("a 17th slot"),
        Err(e) => e,
    };
    assert!(err.contains("restart the joint-control process"), "{err}");
    assert!(err.contains("none is free"), "{err}");
    drop(held);
    assert!(acquire_command_entry(&board, &writer).is_ok());
}

/// A state of layout 1, the one before versions: its type name and size (184 bytes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::RobotState")]
struct RobotStateLayout1 {
    words: [u64; 23],
}

/// A state of a layout after this one.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::RobotState/3")]
struct RobotStateLayout3 {
    words: [u64; 40],
}

/// A command of layout 1 (424 bytes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::Command")]
struct CommandLayout1 {
    words: [u64; 53],
}

#[test]
fn layouts_are_read_from_type_names() {
    assert_eq!(
        layout_of_type_name("skillspring::RobotState", "RobotState"),
        Some(1)
    );
    assert_eq!(
        layout_of_type_name("skillspring::RobotState/2", "RobotState"),
        Some(2)
    );
    assert_eq!(
        layout_of_type_name("skillspring::RobotState/x", "RobotState"),
        None
    );
    assert_eq!(
        layout_of_type_name("skillspring::RobotStateX", "RobotState"),
        None
    );
    assert_eq!(
        layout_of_type_name("other::RobotState/2", "RobotState"),
        None
    );
    // This build's names say this build's layout.
    let state = unsafe { <RobotState as ZeroCopySend>::type_name() };
    let command = unsafe { <Command as ZeroCopySend>::type_name() };
    assert_eq!(layout_of_type_name(state, "RobotState"), Some(SHM_LAYOUT));
    assert_eq!(layout_of_type_name(command, "Command"), Some(SHM_LAYOUT));
    assert_eq!(RobotState::default().layout, Layout(SHM_LAYOUT));
    assert_eq!(Command::default().layout, Layout(SHM_LAYOUT));
}

#[test]
fn a_state_service_of_an_older_layout_is_refused_naming_both() {
    // The joint side of layout 1 came first; this build's reproducer (or joint side) attaches.
    let old = node("old");
    let name = ServiceName::new("skillspring/mixed/state").unwrap();
    let _old_states = old
        .service_builder(&name)
        .publish_subscribe::<RobotStateLayout1>()
        .open_or_create()
        .unwrap();
    let new = node("old");
    let err = match state_service(&new, "mixed") {
        Ok(_) => panic!("a layout-2 process attached to a layout-1 state service"),
        Err(e) => e,
    };
    assert!(err.contains("skillspring/mixed/state"), "{err}");
    assert!(
        err.contains("shared-memory layout 1 (skillspring::RobotState, 184 bytes)"),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "this process has layout 2 ({} bytes)",
            std::mem::size_of::<RobotState>()
        )),
        "{err}"
    );
}

#[test]
fn a_newer_layout_is_refused_by_this_one_naming_both() {
    // This build came first; a process of layout 3 attaches, and this build's opener sees its
    // service the other way round too.
    let ours = node("newer");
    let _states = state_service(&ours, "mixed").unwrap();
    let theirs = node("newer");
    let err =
        match open_layout::<RobotStateLayout3>(&theirs, "skillspring/mixed/state", "RobotState", 3)
        {
            Ok(_) => panic!("a layout-3 process attached to a layout-2 state service"),
            Err(e) => e,
        };
    assert!(
        err.contains("shared-memory layout 2 (skillspring::RobotState/2"),
        "{err}"
    );
    assert!(
        err.contains("this process has layout 3 (320 bytes)"),
        "{err}"
    );
    // The same layout attaches.
    assert!(state_service(&theirs, "mixed").is_ok());
}

#[test]
fn a_command_board_of_another_layout_is_refused_by_reader_and_writer() {
    let node = node("board");
    let name = ServiceName::new("skillspring/mixed/command").unwrap();
    let mut creator = node.service_builder(&name).blackboard_creator::<u64>();
    for key in 0..COMMAND_SLOTS {
        creator = creator.add::<CommandLayout1>(key, CommandLayout1 { words: [0; 53] });
    }
    let _old = creator.create().unwrap();
    let board = command_board(&node, "mixed", 0).unwrap();
    let reader = board.reader_builder().create().unwrap();
    let err = command_entries(&reader).map(|_| ()).unwrap_err();
    assert!(err.contains("is not a skillspring::Command/2"), "{err}");
    assert!(err.contains("another shared-memory layout"), "{err}");
    let writer = open_command_writer(&board, Duration::from_secs(1)).unwrap();
    let err = acquire_command_entry(&board, &writer)
        .map(|_| ())
        .unwrap_err();
    assert!(err.contains("is not a skillspring::Command/2"), "{err}");
}
