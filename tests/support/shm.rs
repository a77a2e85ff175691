//! The robot's shared memory seen from a test: an iceoryx2 node under the test's own prefix
//! (so that parallel tests never meet) and the robot's state service.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use skillspring_proto::shm::{RobotState, ShmServices, STATE_HOLDING};

/// iceoryx2's defaults (as the services use them) under `prefix`.
pub fn iox_config(prefix: &str) -> Config {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).expect("a valid prefix");
    config
}

/// A node of the test's under `config`; it leaves the test's signals alone.
pub fn node(config: &Config) -> Node<ipc::Service> {
    NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("a test node")
}

/// The state service of `robot` (the joint side publishes a `RobotState` every period).
pub fn state_service(
    node: &Node<ipc::Service>,
    robot: &str,
) -> PortFactory<ipc::Service, RobotState, ()> {
    node.service_builder(&ServiceName::new(&ShmServices::for_robot(robot).state).unwrap())
        .publish_subscribe::<RobotState>()
        .open_or_create()
        .expect("the state service")
}

/// A subscriber to the states of `robot`.
pub fn state_subscriber(
    node: &Node<ipc::Service>,
    robot: &str,
) -> Subscriber<ipc::Service, RobotState, ()> {
    state_service(node, robot)
        .subscriber_builder()
        .create()
        .expect("a state subscriber")
}

/// Whether the joint side held in `state` (no command in force).
pub fn holding(state: &RobotState) -> bool {
    state.flags & STATE_HOLDING != 0
}
