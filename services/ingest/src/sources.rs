//! Where a pose comes from: one syntax for the reproducer's `--frame NAME=SOURCE` and the
//! recorder's `--hand`, `--frame` and `--input`, and one way to read a sample of each.
//!
//! | source | key | payload |
//! | --- | --- | --- |
//! | `stream:NAME` | `<prefix>/poses/NAME` | `FramePose` (a mocap bridge, `publish-frame`) |
//! | `ros2:/TOPIC[#CHILD]` | `<domain>/TOPIC/*/*` (rmw_zenoh) | `PoseStamped`, `TransformStamped`, or the `TFMessage` transform of child frame CHILD |
//! | `robot:ROBOT/N` | `<prefix>/joint/ROBOT/effector/N` | `FramePose` (the joint side, `--pose-rate`) |
//! | `fixed:X,Y,Z[,QX,QY,QZ,QW]` | none | the pose given |
//!
//! Every pose is read as a `FramePose` (`world = A local + b`) with its capture time: a ROS 2
//! pose's rotation becomes A and its header stamp the capture time. The quaternion maths is
//! `skillspring_proto::quat`'s.

use std::fmt;
use std::str::FromStr;

use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::quat::{quaternion_of, rotation_matrix, unit_quaternion};
use skillspring_proto::wire::{self, FramePose};
use skillspring_proto::MAX_EFFECTORS;

use crate::ros2::{self, Ros2Type};

/// A position and an orientation (unit quaternion, `[x, y, z, w]` as ROS orders it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

impl Pose {
    pub const IDENTITY: [f64; 4] = skillspring_proto::quat::IDENTITY;

    /// The pose as a frame of three dimensions: A the rotation matrix (row-major), b the position.
    pub fn frame_pose(&self, captured_ns: u64) -> FramePose {
        FramePose {
            a: rotation_matrix(self.orientation).to_vec(),
            b: self.position.to_vec(),
            captured_ns,
        }
    }
}

/// Where poses come from.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    /// `stream:NAME`: a named pose stream.
    Stream(String),
    /// `ros2:/TOPIC[#CHILD]`: a ROS 2 topic over rmw_zenoh; CHILD picks a `TFMessage` transform.
    Ros2 {
        topic: String,
        child: Option<String>,
    },
    /// `robot:ROBOT/N`: effector N of a robot, as its joint side measures it.
    Robot { robot: String, effector: usize },
    /// `fixed:...`: one pose that never changes (and is never stale).
    Fixed(Pose),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    #[error("`{text}`: {why}; a source is stream:NAME, ros2:/TOPIC[#CHILD], robot:ROBOT/N or fixed:X,Y,Z[,QX,QY,QZ,QW]")]
    Syntax { text: String, why: String },
    #[error("{0}")]
    Decode(#[from] wire::DecodeError),
    #[error("{0}")]
    Ros2(#[from] ros2::Ros2Error),
    #[error("the key `{0}` is not a ROS 2 data key of a known type (PoseStamped, TransformStamped, TFMessage)")]
    Ros2Key(String),
    #[error("a pose from `{from}` needs three dimensions (A 3x3, b 3); got b of {dim}")]
    Dimension { from: String, dim: usize },
    #[error("a pose holds a non-finite number")]
    NonFinite,
}

impl FromStr for PoseSource {
    type Err = SourceError;

    fn from_str(s: &str) -> Result<Self, SourceError> {
        let bad = |why: &str| SourceError::Syntax {
            text: s.to_string(),
            why: why.to_string(),
        };
        let (kind, rest) = s.split_once(':').ok_or_else(|| bad("no `kind:`"))?;
        match kind {
            "stream" => {
                check_name("stream", rest).map_err(|e| bad(&e.to_string()))?;
                Ok(PoseSource::Stream(rest.to_string()))
            }
            "ros2" => {
                let (topic, child) = match rest.split_once('#') {
                    Some((t, c)) if !c.is_empty() => (t, Some(c.to_string())),
                    Some(_) => return Err(bad("`#` is followed by the child frame's name")),
                    None => (rest, None),
                };
                // The topic's rule is the ROS 2 module's: a key it cannot make is refused here.
                ros2::topic_key_any_type(0, topic).map_err(|e| bad(&e.to_string()))?;
                Ok(PoseSource::Ros2 {
                    topic: topic.to_string(),
                    child,
                })
            }
            "robot" => {
                let (robot, n) = rest
                    .rsplit_once('/')
                    .ok_or_else(|| bad("robot:ROBOT/N names the robot and the effector"))?;
                check_name("robot", robot).map_err(|e| bad(&e.to_string()))?;
                let effector: usize = n.parse().map_err(|_| bad("N is an effector's index"))?;
                if effector >= MAX_EFFECTORS {
                    return Err(bad(&format!("a robot has effectors 0..{MAX_EFFECTORS}")));
                }
                Ok(PoseSource::Robot {
                    robot: robot.to_string(),
                    effector,
                })
            }
            "fixed" => parse_fixed(rest)
                .map(PoseSource::Fixed)
                .map_err(|why| bad(&why)),
            _ => Err(bad(&format!("unknown kind `{kind}`"))),
        }
    }
}

/// `X,Y,Z` (one to three numbers; the rest 0) and optionally `,QX,QY,QZ,QW`.
fn parse_fixed(text: &str) -> Result<Pose, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| "fixed: takes numbers separated by commas".to_string())?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err("fixed: takes finite numbers".into());
    }
    let mut position = [0.0; 3];
    let orientation = match v.len() {
        1..=3 => {
            position[..v.len()].copy_from_slice(&v);
            Pose::IDENTITY
        }
        7 => {
            position.copy_from_slice(&v[..3]);
            unit_quaternion([v[3], v[4], v[5], v[6]])?
        }
        _ => return Err("fixed: takes X[,Y[,Z]] or X,Y,Z,QX,QY,QZ,QW".into()),
    };
    Ok(Pose {
        position,
        orientation,
    })
}

impl fmt::Display for PoseSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PoseSource::Stream(name) => write!(f, "stream:{name}"),
            PoseSource::Ros2 { topic, child: None } => write!(f, "ros2:{topic}"),
            PoseSource::Ros2 {
                topic,
                child: Some(c),
            } => write!(f, "ros2:{topic}#{c}"),
            PoseSource::Robot { robot, effector } => write!(f, "robot:{robot}/{effector}"),
            PoseSource::Fixed(p) => {
                let [x, y, z] = p.position;
                let [qx, qy, qz, qw] = p.orientation;
                write!(f, "fixed:{x},{y},{z},{qx},{qy},{qz},{qw}")
            }
        }
    }
}

impl PoseSource {
    /// The key expression its samples arrive on (none for a fixed pose).
    pub fn key(&self, keys: &Keys, ros_domain: u32) -> Result<Option<String>, SourceError> {
        Ok(match self {
            PoseSource::Stream(name) => Some(keys.pose(name)),
            PoseSource::Ros2 { topic, .. } => Some(ros2::topic_key_any_type(ros_domain, topic)?),
            PoseSource::Robot { robot, effector } => Some(keys.effector_pose(robot, *effector)),
            PoseSource::Fixed(_) => None,
        })
    }

    /// Reads one sample that arrived on `key`: its pose and capture time, or `None` when the
    /// sample holds no pose of this source (a `TFMessage` without the child frame). Bounded by
    /// the payload (the decoders believe no claimed length); the caller bounds its size first.
    pub fn decode(
        &self,
        key: &str,
        encoding: &str,
        payload: &[u8],
    ) -> Result<Option<FramePose>, SourceError> {
        match self {
            PoseSource::Stream(_) | PoseSource::Robot { .. } => {
                let pose: FramePose = wire::decode(encoding, payload)?;
                if pose.a.iter().chain(&pose.b).any(|v| !v.is_finite()) {
                    return Err(SourceError::NonFinite);
                }
                Ok(Some(pose))
            }
            PoseSource::Ros2 { child, .. } => {
                let ty: Ros2Type = ros2::parse_key(key)
                    .and_then(|k| k.ty)
                    .ok_or_else(|| SourceError::Ros2Key(key.to_string()))?;
                let Some(stamped) = ros2::decode_pose(ty, payload, child.as_deref())? else {
                    return Ok(None);
                };
                let pose = Pose {
                    position: stamped.position,
                    orientation: stamped.orientation,
                };
                Ok(Some(pose.frame_pose(stamped.stamp_ns)))
            }
            PoseSource::Fixed(p) => Ok(Some(p.frame_pose(wire::unix_ns()))),
        }
    }
}

/// The pose of a three-dimensional `FramePose` (A a rotation, b the position).
pub fn pose_of(frame: &FramePose, source: &PoseSource) -> Result<Pose, SourceError> {
    if frame.b.len() != 3 || frame.a.len() != 9 {
        return Err(SourceError::Dimension {
            from: source.to_string(),
            dim: frame.b.len(),
        });
    }
    let a: [f64; 9] = frame.a[..].try_into().expect("nine numbers, checked above");
    Ok(Pose {
        position: [frame.b[0], frame.b[1], frame.b[2]],
        orientation: quaternion_of(&a),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<PoseSource, SourceError> {
        s.parse()
    }

    #[test]
    fn every_kind_parses_and_prints_back() {
        for s in [
            "stream:box",
            "ros2:/mocap/hand",
            "ros2:/tf#right_hand",
            "robot:arm1/1",
        ] {
            assert_eq!(parse(s).unwrap().to_string(), s);
        }
        assert_eq!(
            parse("fixed:0.5,0,0.4").unwrap(),
            PoseSource::Fixed(Pose {
                position: [0.5, 0.0, 0.4],
                orientation: Pose::IDENTITY
            })
        );
        let PoseSource::Fixed(p) = parse("fixed:1,2,3,0,0,0.7071068,0.7071068").unwrap() else {
            panic!("a fixed pose")
        };
        assert!((p.orientation[2] - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        let again = parse(&PoseSource::Fixed(p).to_string()).unwrap();
        assert_eq!(again, PoseSource::Fixed(p));
    }

    #[test]
    fn bad_sources_are_refused_with_the_syntax() {
        for s in [
            "box",
            "stream:",
            "stream:a/b",
            "stream:*",
            "ros2:topic",
            "ros2:/a#",
            "ros2:/a*b",
            "robot:arm",
            "robot:arm/x",
            "robot:arm/99",
            "robot:a*/1",
            "fixed:",
            "fixed:1,2,3,4",
            "fixed:1,2,nan",
            "fixed:0,0,0,0,0,0,2",
            "mocap:box",
        ] {
            let e = parse(s).expect_err(s).to_string();
            assert!(e.contains("stream:NAME"), "{s}: {e}");
        }
    }

    #[test]
    fn keys_follow_the_prefix_and_the_ros_domain() {
        let keys = Keys::new("lab").unwrap();
        assert_eq!(
            parse("stream:box").unwrap().key(&keys, 0).unwrap().unwrap(),
            "lab/poses/box"
        );
        assert_eq!(
            parse("robot:arm/1")
                .unwrap()
                .key(&keys, 0)
                .unwrap()
                .unwrap(),
            "lab/joint/arm/effector/1"
        );
        assert_eq!(
            parse("ros2:/mocap/hand")
                .unwrap()
                .key(&keys, 7)
                .unwrap()
                .unwrap(),
            "7/mocap/hand/*/*"
        );
        assert_eq!(parse("fixed:1").unwrap().key(&keys, 0).unwrap(), None);
    }

    #[test]
    fn a_stream_sample_is_a_frame_pose_and_anything_else_is_refused() {
        let source = parse("stream:box").unwrap();
        let pose = Pose {
            position: [0.1, 0.2, 0.3],
            orientation: Pose::IDENTITY,
        }
        .frame_pose(42);
        let bytes = wire::encode(&pose);
        let enc = wire::encoding_of::<FramePose>();
        assert_eq!(
            source.decode("skill/poses/box", &enc, &bytes).unwrap(),
            Some(pose.clone())
        );
        assert!(source
            .decode("skill/poses/box", "text/plain", &bytes)
            .is_err());
        assert!(source
            .decode("skill/poses/box", &enc, &bytes[..10])
            .is_err());
        let mut nan = pose;
        nan.b[0] = f64::NAN;
        assert_eq!(
            source.decode("skill/poses/box", &enc, &wire::encode(&nan)),
            Err(SourceError::NonFinite)
        );
        let ros = parse("ros2:/hand").unwrap();
        assert!(matches!(
            ros.decode("0/hand/x/y", "", &[]),
            Err(SourceError::Ros2Key(_))
        ));
    }
}
