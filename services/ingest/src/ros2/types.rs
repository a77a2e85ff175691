//! The three pose-bearing messages, field for field, and their ROS names, type hashes and
//! definitions (MCAP's schemas).

use std::fmt;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

// --- The messages, field for field as their .msg files (ROS 2 Jazzy) ----------------------------

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The .msg file's defaults: `w 1`, the identity.
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// A message of one of the three types: what [`encode`] writes and [`decode`] reads.
pub trait Ros2Message: Serialize + DeserializeOwned {
    const TYPE: Ros2Type;
}

impl Ros2Message for PoseStamped {
    const TYPE: Ros2Type = Ros2Type::PoseStamped;
}

impl Ros2Message for TransformStamped {
    const TYPE: Ros2Type = Ros2Type::TransformStamped;
}

impl Ros2Message for TfMessage {
    const TYPE: Ros2Type = Ros2Type::TfMessage;
}

// --- Types: names, hashes, definitions ----------------------------------------------------------

/// The type of a pose-bearing topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Ros2Type {
    PoseStamped,
    TransformStamped,
    TfMessage,
}

impl Ros2Type {
    pub const ALL: [Ros2Type; 3] = [
        Ros2Type::PoseStamped,
        Ros2Type::TransformStamped,
        Ros2Type::TfMessage,
    ];

    /// The ROS name, `geometry_msgs/msg/PoseStamped` (MCAP's schema name).
    pub fn ros_name(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => "geometry_msgs/msg/PoseStamped",
            Ros2Type::TransformStamped => "geometry_msgs/msg/TransformStamped",
            Ros2Type::TfMessage => "tf2_msgs/msg/TFMessage",
        }
    }

    /// The DDS-mangled name rmw_zenoh puts in its keys.
    pub fn dds_name(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => "geometry_msgs::msg::dds_::PoseStamped_",
            Ros2Type::TransformStamped => "geometry_msgs::msg::dds_::TransformStamped_",
            Ros2Type::TfMessage => "tf2_msgs::msg::dds_::TFMessage_",
        }
    }

    /// The type of a DDS-mangled name, if it is one of the three.
    pub fn from_dds_name(name: &str) -> Option<Ros2Type> {
        Ros2Type::ALL.into_iter().find(|t| t.dds_name() == name)
    }

    /// The type of a ROS name (`geometry_msgs/msg/PoseStamped`), if it is one of the three.
    pub fn from_ros_name(name: &str) -> Option<Ros2Type> {
        Ros2Type::ALL.into_iter().find(|t| t.ros_name() == name)
    }

    /// The RIHS01 type hash of ROS 2 Jazzy (REP 2011), as a Jazzy publisher puts it in its key.
    /// Computed by rosbags 0.11.9's `hash_rihs01`, which gives std_msgs/String's known
    /// `RIHS01_df668c74...`; the three agree with hashes published elsewhere.
    pub fn type_hash(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => {
                "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
            }
            Ros2Type::TransformStamped => {
                "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206"
            }
            Ros2Type::TfMessage => {
                "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
            }
        }
    }

    /// The full `ros2msg` definition MCAP and Foxglove expect: the type's .msg text, then each
    /// type it uses as a `MSG: pkg/Name` block (the .msg files of Jazzy, comments dropped).
    pub fn message_definition(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => POSE_STAMPED_DEFINITION,
            Ros2Type::TransformStamped => TRANSFORM_STAMPED_DEFINITION,
            Ros2Type::TfMessage => TF_MESSAGE_DEFINITION,
        }
    }
}

impl fmt::Display for Ros2Type {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ros_name())
    }
}

// The .msg texts (common_interfaces, rcl_interfaces and geometry2 for Jazzy), as literals so
// that `concat!` can join them.
macro_rules! separator {
    () => {
        "================================================================================\n"
    };
}
macro_rules! time_msg {
    () => {
        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    };
}
macro_rules! header_msg {
    () => {
        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    };
}
macro_rules! point_msg {
    () => {
        "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    };
}
macro_rules! vector3_msg {
    () => {
        "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    };
}
macro_rules! quaternion_msg {
    () => {
        "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    };
}
macro_rules! pose_msg {
    () => {
        "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    };
}
macro_rules! transform_msg {
    () => {
        "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    };
}
/// TransformStamped's text and the messages it uses.
macro_rules! transform_stamped_definition {
    () => {
        concat!(
            "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
            separator!(),
            header_msg!(),
            separator!(),
            time_msg!(),
            separator!(),
            transform_msg!(),
            separator!(),
            vector3_msg!(),
            separator!(),
            quaternion_msg!(),
        )
    };
}

const POSE_STAMPED_DEFINITION: &str = concat!(
    "std_msgs/Header header\nPose pose\n",
    separator!(),
    header_msg!(),
    separator!(),
    time_msg!(),
    separator!(),
    pose_msg!(),
    separator!(),
    point_msg!(),
    separator!(),
    quaternion_msg!(),
);

const TRANSFORM_STAMPED_DEFINITION: &str = transform_stamped_definition!();

// A TFMessage's definition holds TransformStamped's whole, after its own line.
const TF_MESSAGE_DEFINITION: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    separator!(),
    "MSG: geometry_msgs/TransformStamped\n",
    transform_stamped_definition!(),
);
