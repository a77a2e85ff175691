//! CDR: messages to and from their bytes (with the encapsulation header), and the pose in a
//! sample of each type.

use byteorder::{BigEndian, LittleEndian};
use skillspring_proto::quat;

use super::{
    Header, Point, Pose, PoseStamped, Quaternion, Ros2Error, Ros2Message, Ros2Type, TfMessage,
    Time, TransformStamped, CDR_BE, CDR_LE, MAX_PAYLOAD,
};

// --- CDR ----------------------------------------------------------------------------------------

/// A message serialized as rmw_zenoh publishes it: the CDR little-endian encapsulation header
/// (0x00 0x01 0x00 0x00), then the message.
pub fn encode<M: Ros2Message>(msg: &M) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Cannot fail: a Vec never refuses a write, and every sequence of these types (a Vec) tells
    // the serializer its length first.
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut out, msg)
        .expect("CDR of a ROS 2 message into a Vec");
    out
}

/// Reads a full serialized message (with its encapsulation header), bounded by the payload:
/// refuses more than [`MAX_PAYLOAD`] bytes, an encapsulation other than plain CDR, and more than
/// 3 bytes after the message (a sender may pad to 4).
pub fn decode<M: Ros2Message>(payload: &[u8]) -> Result<M, Ros2Error> {
    let ty = M::TYPE.ros_name();
    if payload.len() > MAX_PAYLOAD {
        return Err(Ros2Error::TooLarge { got: payload.len() });
    }
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        return Err(Ros2Error::NoEncapsulation { got: payload.len() });
    };
    // The representation id is big endian whatever the body's order; the options (bytes 2-3)
    // carry nothing for plain CDR.
    let (msg, used) = match u16::from_be_bytes([header[0], header[1]]) {
        CDR_LE => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        CDR_BE => cdr_encoding::from_bytes::<M, BigEndian>(body),
        other => return Err(Ros2Error::Representation(other)),
    }
    .map_err(|e| Ros2Error::Cdr {
        ty,
        detail: e.to_string(),
    })?;
    let extra = body.len() - used;
    if extra > 3 {
        return Err(Ros2Error::TrailingBytes { ty, extra });
    }
    Ok(msg)
}

// --- Poses --------------------------------------------------------------------------------------

/// A pose read from a ROS 2 message.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedPose {
    pub position: [f64; 3],
    /// A unit quaternion `[x, y, z, w]` as ROS orders it.
    pub orientation: [f64; 4],
    /// The header stamp, UNIX ns.
    pub stamp_ns: u64,
    /// The header's frame: the frame the pose is expressed in.
    pub frame_id: String,
}

/// The pose in a sample of type `ty`: a `PoseStamped`'s pose; a `TransformStamped`'s transform
/// (translation as position); the transform of `child_frame` in a `TFMessage` (`None` when the
/// message has none: a /tf message carries some frames only). A `TransformStamped` of another
/// child frame than `child_frame`, when one is given, is `None` too; a `PoseStamped` has no
/// child frame and ignores it.
///
/// Refuses what [`decode`] refuses, non-finite numbers, a stamp before 1970 or with 10^9 ns or
/// more, and a quaternion more than 1 % from unit norm; the quaternion is returned normalised,
/// and the zero quaternion (not filled in) reads as the identity.
pub fn decode_pose(
    ty: Ros2Type,
    payload: &[u8],
    child_frame: Option<&str>,
) -> Result<Option<StampedPose>, Ros2Error> {
    let (header, position, rotation) = match ty {
        Ros2Type::PoseStamped => {
            let m: PoseStamped = decode(payload)?;
            let p = m.pose.position;
            (m.header, [p.x, p.y, p.z], m.pose.orientation)
        }
        Ros2Type::TransformStamped => {
            let m: TransformStamped = decode(payload)?;
            if child_frame.is_some_and(|c| c != m.child_frame_id) {
                return Ok(None);
            }
            let t = m.transform.translation;
            (m.header, [t.x, t.y, t.z], m.transform.rotation)
        }
        Ros2Type::TfMessage => {
            let child = child_frame.ok_or(Ros2Error::NoChildFrame)?;
            let m: TfMessage = decode(payload)?;
            let Some(found) = m.transforms.into_iter().find(|t| t.child_frame_id == child) else {
                return Ok(None);
            };
            let t = found.transform.translation;
            (found.header, [t.x, t.y, t.z], found.transform.rotation)
        }
    };
    if position.iter().any(|v| !v.is_finite()) {
        return Err(Ros2Error::NonFinite { field: "position" });
    }
    let q = [rotation.x, rotation.y, rotation.z, rotation.w];
    if q.iter().any(|v| !v.is_finite()) {
        return Err(Ros2Error::NonFinite {
            field: "orientation",
        });
    }
    Ok(Some(StampedPose {
        position,
        orientation: unit_quaternion(q)?,
        stamp_ns: stamp_ns(header.stamp)?,
        frame_id: header.frame_id,
    }))
}

/// A `PoseStamped` of `pose`, serialized with its encapsulation header. A stamp past 2038
/// (more seconds than ROS's i32 holds) saturates at `i32::MAX` s.
pub fn encode_pose_stamped(pose: &StampedPose) -> Vec<u8> {
    let [x, y, z] = pose.position;
    let [qx, qy, qz, qw] = pose.orientation;
    encode(&PoseStamped {
        header: Header {
            stamp: time_of_ns(pose.stamp_ns),
            frame_id: pose.frame_id.clone(),
        },
        pose: Pose {
            position: Point { x, y, z },
            orientation: Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            },
        },
    })
}

/// The ROS time of UNIX ns (saturating past 2038).
pub fn time_of_ns(ns: u64) -> Time {
    Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: (ns % 1_000_000_000) as u32,
    }
}

/// UNIX ns of a header stamp; refuses a stamp before 1970 or one with 10^9 ns or more.
fn stamp_ns(t: Time) -> Result<u64, Ros2Error> {
    if t.sec < 0 {
        return Err(Ros2Error::NegativeStamp { sec: t.sec });
    }
    if t.nanosec >= 1_000_000_000 {
        return Err(Ros2Error::Nanosec(t.nanosec));
    }
    // At most (2^31 - 1) * 10^9 + 10^9 - 1 < 2^64.
    Ok(t.sec as u64 * 1_000_000_000 + u64::from(t.nanosec))
}

/// `q` normalised ([`quat::normalised`]), or the error that says why not.
fn unit_quaternion(q: [f64; 4]) -> Result<[f64; 4], Ros2Error> {
    quat::normalised(q).ok_or(Ros2Error::Quaternion {
        q,
        norm: quat::quaternion_norm(q),
    })
}
