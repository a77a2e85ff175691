use super::keys::is_type_hash;
use super::*;

/// `proto/golden/ros2_pose_stamped.json` (kept with the other golden files: the Python tests
/// read it there): the bytes below, which the Python test checks
/// rosbags (an independent CDR implementation) writes byte for byte.
const GOLDEN: &str = include_str!("../../../../proto/golden/ros2_pose_stamped.json");

const WORLD: [u8; 6] = *b"world\0";

fn le(v: f64) -> [u8; 8] {
    v.to_le_bytes()
}

/// A PoseStamped by hand from the CDR spec. Offsets count from the end of the 4-byte
/// encapsulation header; each primitive is aligned to its own size.
fn pose_stamped_bytes() -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00]; // CDR_LE, options 0
    b.extend_from_slice(&[0x00, 0xf1, 0x53, 0x65]); // 0: stamp.sec = 1700000000 (0x6553f100)
    b.extend_from_slice(&[0x15, 0xcd, 0x5b, 0x07]); // 4: stamp.nanosec = 123456789 (0x075bcd15)
    b.extend_from_slice(&[0x06, 0x00, 0x00, 0x00]); // 8: frame_id length, NUL included
    b.extend_from_slice(&WORLD); // 12..18
    b.extend_from_slice(&[0; 6]); // 18..24: pad to 8 for the doubles
    b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xe0, 0x3f]); // 24: x = 0.5
    b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xf4, 0xbf]); // 32: y = -1.25
    b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0x00, 0x40]); // 40: z = 2.0
    b.extend_from_slice(&[0; 8]); // 48: qx = 0
    b.extend_from_slice(&[0; 8]); // 56: qy = 0
    b.extend_from_slice(&[0x33, 0x33, 0x33, 0x33, 0x33, 0x33, 0xe3, 0x3f]); // 64: qz = 0.6
    b.extend_from_slice(&[0x9a, 0x99, 0x99, 0x99, 0x99, 0x99, 0xe9, 0x3f]); // 72: qw = 0.8
    assert_eq!(b.len(), 4 + 80);
    b
}

fn pose_stamped() -> PoseStamped {
    PoseStamped {
        header: Header {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 123_456_789,
            },
            frame_id: "world".into(),
        },
        pose: Pose {
            position: Point {
                x: 0.5,
                y: -1.25,
                z: 2.0,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.6,
                w: 0.8,
            },
        },
    }
}

/// A TFMessage of two transforms (`hand`, then `tool`), by hand.
fn tf_message_bytes() -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend_from_slice(&2u32.to_le_bytes()); // 0: transforms.len = 2
                                              // transforms[0]
    b.extend_from_slice(&1_700_000_000i32.to_le_bytes()); // 4: sec
    b.extend_from_slice(&500_000_000u32.to_le_bytes()); // 8: nanosec
    b.extend_from_slice(&6u32.to_le_bytes()); // 12: frame_id length
    b.extend_from_slice(&WORLD); // 16..22
    b.extend_from_slice(&[0; 2]); // 22..24: pad to 4
    b.extend_from_slice(&5u32.to_le_bytes()); // 24: child_frame_id length
    b.extend_from_slice(b"hand\0"); // 28..33
    b.extend_from_slice(&[0; 7]); // 33..40: pad to 8
    for v in [0.25, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0] {
        b.extend_from_slice(&le(v)); // 40..96: translation, rotation
    }
    // transforms[1]
    b.extend_from_slice(&1_700_000_001i32.to_le_bytes()); // 96: sec
    b.extend_from_slice(&0u32.to_le_bytes()); // 100: nanosec
    b.extend_from_slice(&6u32.to_le_bytes()); // 104: frame_id length
    b.extend_from_slice(&WORLD); // 108..114
    b.extend_from_slice(&[0; 2]); // 114..116
    b.extend_from_slice(&5u32.to_le_bytes()); // 116: child_frame_id length
    b.extend_from_slice(b"tool\0"); // 120..125
    b.extend_from_slice(&[0; 3]); // 125..128
    for v in [-0.5, 0.0, 0.125, 0.0, 1.0, 0.0, 0.0] {
        b.extend_from_slice(&le(v)); // 128..184
    }
    assert_eq!(b.len(), 4 + 184);
    b
}

fn transform(child: &str, sec: i32, nanosec: u32, t: [f64; 3], q: [f64; 4]) -> TransformStamped {
    TransformStamped {
        header: Header {
            stamp: Time { sec, nanosec },
            frame_id: "world".into(),
        },
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 {
                x: t[0],
                y: t[1],
                z: t[2],
            },
            rotation: Quaternion {
                x: q[0],
                y: q[1],
                z: q[2],
                w: q[3],
            },
        },
    }
}

fn tf_message() -> TfMessage {
    TfMessage {
        transforms: vec![
            transform(
                "hand",
                1_700_000_000,
                500_000_000,
                [0.25, 0.5, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ),
            transform(
                "tool",
                1_700_000_001,
                0,
                [-0.5, 0.0, 0.125],
                [0.0, 1.0, 0.0, 0.0],
            ),
        ],
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn golden_hex(name: &str) -> String {
    let golden: serde_json::Value = serde_json::from_str(GOLDEN).unwrap();
    golden[name]["cdr_hex"].as_str().unwrap().to_string()
}

#[test]
fn hand_written_bytes_are_the_golden_file_and_the_encoder() {
    assert_eq!(hex(&pose_stamped_bytes()), golden_hex("pose_stamped"));
    assert_eq!(hex(&tf_message_bytes()), golden_hex("tf_message"));
    assert_eq!(encode(&pose_stamped()), pose_stamped_bytes());
    assert_eq!(encode(&tf_message()), tf_message_bytes());
}

#[test]
fn decodes_the_hand_written_bytes() {
    assert_eq!(
        decode::<PoseStamped>(&pose_stamped_bytes()).unwrap(),
        pose_stamped()
    );
    assert_eq!(
        decode::<TfMessage>(&tf_message_bytes()).unwrap(),
        tf_message()
    );
    let pose = decode_pose(Ros2Type::PoseStamped, &pose_stamped_bytes(), None)
        .unwrap()
        .unwrap();
    assert_eq!(pose.position, [0.5, -1.25, 2.0]);
    assert!((pose.orientation[2] - 0.6).abs() < 1e-15 && (pose.orientation[3] - 0.8).abs() < 1e-15);
    assert_eq!(pose.stamp_ns, 1_700_000_000_123_456_789);
    assert_eq!(pose.frame_id, "world");
}

#[test]
fn tf_message_gives_the_child_frame_asked_for() {
    let bytes = tf_message_bytes();
    let tool = decode_pose(Ros2Type::TfMessage, &bytes, Some("tool"))
        .unwrap()
        .unwrap();
    assert_eq!(tool.position, [-0.5, 0.0, 0.125]);
    assert_eq!(tool.orientation, [0.0, 1.0, 0.0, 0.0]);
    assert_eq!(tool.stamp_ns, 1_700_000_001_000_000_000);
    let hand = decode_pose(Ros2Type::TfMessage, &bytes, Some("hand"))
        .unwrap()
        .unwrap();
    assert_eq!(hand.position, [0.25, 0.5, 1.0]);
    assert_eq!(hand.stamp_ns, 1_700_000_000_500_000_000);
    assert_eq!(
        decode_pose(Ros2Type::TfMessage, &bytes, Some("elbow")),
        Ok(None)
    );
    assert_eq!(
        decode_pose(Ros2Type::TfMessage, &bytes, None),
        Err(Ros2Error::NoChildFrame)
    );
}

#[test]
fn transform_stamped_gives_its_transform() {
    let t = transform("tool", 3, 7, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 0.0]);
    let bytes = encode(&t);
    let pose = decode_pose(Ros2Type::TransformStamped, &bytes, None)
        .unwrap()
        .unwrap();
    assert_eq!(pose.position, [1.0, 2.0, 3.0]);
    // The zero quaternion is the identity.
    assert_eq!(pose.orientation, [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(pose.stamp_ns, 3_000_000_007);
    assert!(
        decode_pose(Ros2Type::TransformStamped, &bytes, Some("tool"))
            .unwrap()
            .is_some()
    );
    assert_eq!(
        decode_pose(Ros2Type::TransformStamped, &bytes, Some("hand")),
        Ok(None)
    );
}

#[test]
fn big_endian_cdr_is_read() {
    // The same PoseStamped, big endian: every primitive reversed, the layout unchanged.
    let mut b = vec![0x00, 0x00, 0x00, 0x00];
    b.extend_from_slice(&1_700_000_000i32.to_be_bytes());
    b.extend_from_slice(&123_456_789u32.to_be_bytes());
    b.extend_from_slice(&6u32.to_be_bytes());
    b.extend_from_slice(&WORLD);
    b.extend_from_slice(&[0; 6]);
    for v in [0.5, -1.25, 2.0, 0.0, 0.0, 0.6, 0.8] {
        b.extend_from_slice(&f64::to_be_bytes(v));
    }
    assert_eq!(decode::<PoseStamped>(&b).unwrap(), pose_stamped());
}

#[test]
fn round_trips() {
    let pose = StampedPose {
        position: [0.1, -0.2, 0.3],
        orientation: [
            0.0,
            0.0,
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        ],
        stamp_ns: 1_765_000_000_000_000_001,
        frame_id: "base_link".into(),
    };
    let back = decode_pose(Ros2Type::PoseStamped, &encode_pose_stamped(&pose), None)
        .unwrap()
        .unwrap();
    assert_eq!(back.position, pose.position);
    assert_eq!(back.stamp_ns, pose.stamp_ns);
    assert_eq!(back.frame_id, pose.frame_id);
    for (a, b) in back.orientation.iter().zip(&pose.orientation) {
        assert!((a - b).abs() < 1e-15);
    }
    let t = transform("x", 1, 2, [4.0, 5.0, 6.0], [0.5, 0.5, 0.5, 0.5]);
    assert_eq!(decode::<TransformStamped>(&encode(&t)).unwrap(), t);
    let empty = TfMessage::default();
    assert_eq!(decode::<TfMessage>(&encode(&empty)).unwrap(), empty);
    // Stamps past 2038 saturate rather than wrap.
    assert_eq!(time_of_ns(u64::MAX).sec, i32::MAX);
}

#[test]
fn truncation_at_every_offset_is_an_error() {
    for bytes in [pose_stamped_bytes(), tf_message_bytes()] {
        for cut in 0..bytes.len() {
            let short = &bytes[..cut];
            for ty in Ros2Type::ALL {
                assert!(
                    decode_pose(ty, short, Some("tool")).is_err(),
                    "{ty} accepted {cut} of {} bytes",
                    bytes.len()
                );
            }
        }
    }
}

#[test]
fn a_huge_claimed_count_is_refused_without_allocating_it() {
    // 2^31 transforms claimed in 40 bytes. Believed, the claim would be 2^31 x 160 B = 343
    // GB, which no allocator grants: an eager preallocation would abort this test.
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend_from_slice(&(1u32 << 31).to_le_bytes());
    b.extend_from_slice(&[0x01; 32]);
    assert_eq!(b.len(), 40);
    let err = decode_pose(Ros2Type::TfMessage, &b, Some("tool")).unwrap_err();
    assert!(matches!(err, Ros2Error::Cdr { .. }), "{err}");
    // A string length of 2^32 - 1 likewise.
    let mut b = pose_stamped_bytes();
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        decode::<PoseStamped>(&b),
        Err(Ros2Error::Cdr { .. })
    ));
}

#[test]
fn refusals() {
    let good = pose_stamped_bytes();
    let with = |offset: usize, bytes: &[u8]| {
        let mut b = good.clone();
        b[offset..offset + bytes.len()].copy_from_slice(bytes);
        decode_pose(Ros2Type::PoseStamped, &b, None)
    };
    // Encapsulations other than plain CDR: XCDR2 little endian, parameter list.
    assert_eq!(with(0, &[0x00, 0x07]), Err(Ros2Error::Representation(7)));
    assert_eq!(with(0, &[0x00, 0x03]), Err(Ros2Error::Representation(3)));
    assert_eq!(
        decode_pose(Ros2Type::PoseStamped, &good[..3], None),
        Err(Ros2Error::NoEncapsulation { got: 3 })
    );
    // Non-finite numbers.
    assert_eq!(
        with(4 + 32, &le(f64::NAN)),
        Err(Ros2Error::NonFinite { field: "position" })
    );
    assert_eq!(
        with(4 + 72, &le(f64::INFINITY)),
        Err(Ros2Error::NonFinite {
            field: "orientation"
        })
    );
    // Stamps.
    assert_eq!(
        with(4, &(-1i32).to_le_bytes()),
        Err(Ros2Error::NegativeStamp { sec: -1 })
    );
    assert_eq!(
        with(8, &1_000_000_000u32.to_le_bytes()),
        Err(Ros2Error::Nanosec(1_000_000_000))
    );
    // A quaternion 2 % off unit norm is refused; 0.5 % off is normalised.
    assert!(matches!(
        with(4 + 72, &le(0.8 * 1.02 + 0.0072)),
        Err(Ros2Error::Quaternion { .. })
    ));
    let q = with(4 + 64, &le(0.6 * 1.005)).unwrap().unwrap().orientation;
    assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
    // Too large, and trailing bytes beyond padding.
    let mut big = good.clone();
    big.resize(MAX_PAYLOAD + 1, 0);
    assert_eq!(
        decode_pose(Ros2Type::PoseStamped, &big, None),
        Err(Ros2Error::TooLarge {
            got: MAX_PAYLOAD + 1
        })
    );
    let mut padded = good.clone();
    padded.extend_from_slice(&[0; 3]);
    assert!(decode_pose(Ros2Type::PoseStamped, &padded, None).is_ok());
    padded.push(0);
    assert!(matches!(
        decode_pose(Ros2Type::PoseStamped, &padded, None),
        Err(Ros2Error::TrailingBytes { extra: 4, .. })
    ));
    // Bad UTF-8 in a string.
    assert!(matches!(with(12, &[0xff]), Err(Ros2Error::Cdr { .. })));
}

#[test]
fn type_hashes_and_attachment_are_the_golden_file() {
    let golden: serde_json::Value = serde_json::from_str(GOLDEN).unwrap();
    for ty in Ros2Type::ALL {
        assert_eq!(golden["type_hashes"][ty.ros_name()], ty.type_hash(), "{ty}");
    }
    let a = &golden["rmw_attachment"];
    let gid: [u8; 16] = std::array::from_fn(|i| i as u8);
    assert_eq!(a["source_gid_hex"], hex(&gid));
    let bytes = rmw_attachment(
        a["sequence_number"].as_i64().unwrap(),
        a["source_timestamp_ns"].as_i64().unwrap(),
        gid,
    );
    assert_eq!(a["hex"], hex(&bytes));
}

#[test]
fn type_names() {
    for ty in Ros2Type::ALL {
        assert_eq!(Ros2Type::from_dds_name(ty.dds_name()), Some(ty));
        assert_eq!(Ros2Type::from_ros_name(ty.ros_name()), Some(ty));
        assert!(is_type_hash(ty.type_hash()));
    }
    assert_eq!(
        Ros2Type::from_dds_name("std_msgs::msg::dds_::String_"),
        None
    );
    assert_eq!(Ros2Type::TfMessage.to_string(), "tf2_msgs/msg/TFMessage");
}

#[test]
fn message_definitions_define_every_type_they_use() {
    const BUILTIN: [&str; 4] = ["int32", "uint32", "float64", "string"];
    for ty in Ros2Type::ALL {
        let def = ty.message_definition();
        let blocks: Vec<&str> = def
            .split("================================================================================\n")
            .collect();
        let (package, _) = ty.ros_name().split_once('/').unwrap();
        let mut defined: Vec<String> = vec![ty.ros_name().replace("/msg/", "/")];
        let mut used: Vec<String> = Vec::new();
        for (i, block) in blocks.iter().enumerate() {
            let mut lines = block.lines();
            let pkg = if i == 0 {
                package.to_string()
            } else {
                let name = lines.next().unwrap().strip_prefix("MSG: ").unwrap();
                defined.push(name.to_string());
                name.split_once('/').unwrap().0.to_string()
            };
            for line in lines {
                let field_type = line.split(' ').next().unwrap().trim_end_matches("[]");
                if BUILTIN.contains(&field_type) {
                    continue;
                }
                used.push(if field_type.contains('/') {
                    field_type.to_string()
                } else {
                    format!("{pkg}/{field_type}")
                });
            }
        }
        for u in &used {
            assert!(defined.contains(u), "{ty}: {u} is used but not defined");
        }
        assert_eq!(
            defined.len(),
            used.iter().collect::<std::collections::BTreeSet<_>>().len() + 1,
            "{ty}"
        );
    }
    assert!(Ros2Type::PoseStamped
        .message_definition()
        .starts_with("std_msgs/Header header\nPose pose\n====="));
}

#[test]
fn keys() {
    assert_eq!(
        topic_key(0, "/hand", Ros2Type::PoseStamped).unwrap(),
        "0/hand/geometry_msgs::msg::dds_::PoseStamped_/*"
    );
    assert_eq!(
        topic_key_any_type(7, "/robot1/hand_pose").unwrap(),
        "7/robot1/hand_pose/*/*"
    );
    assert_eq!(
        data_key(0, "/tf", Ros2Type::TfMessage).unwrap(),
        "0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    );
    for bad in [
        "", "/", "hand", "/hand/", "//hand", "/a//b", "/ha*nd", "/**", "/h$", "/h#c", "/h?",
        "/ha nd", "/1hand", "/a/2b", "/~/x", "/é",
    ] {
        assert!(
            matches!(topic_key_any_type(0, bad), Err(Ros2Error::TopicName { .. })),
            "{bad:?} was accepted"
        );
    }
    let long = format!("/{}", "a".repeat(MAX_TOPIC_LEN));
    assert!(topic_key(0, &long, Ros2Type::PoseStamped).is_err());
}

#[test]
fn parse_keys() {
    let key = data_key(0, "/robot1/hand_pose", Ros2Type::PoseStamped).unwrap();
    assert_eq!(
        parse_key(&key),
        Some(Ros2Key {
            domain: 0,
            topic: "/robot1/hand_pose".into(),
            ty: Some(Ros2Type::PoseStamped),
            type_name: "geometry_msgs::msg::dds_::PoseStamped_".into(),
        })
    );
    let chatter = parse_key(
        "42/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    )
    .unwrap();
    assert_eq!(
        (chatter.domain, chatter.topic.as_str(), chatter.ty),
        (42, "/chatter", None)
    );
    let humble = parse_key("0/tf/tf2_msgs::msg::dds_::TFMessage_/TypeHashNotSupported").unwrap();
    assert_eq!(humble.ty, Some(Ros2Type::TfMessage));
    let hash = Ros2Type::PoseStamped.type_hash();
    let ty = Ros2Type::PoseStamped.dds_name();
    for bad in [
        format!("0/hand/{ty}"),
        format!("0/{ty}/{hash}"),
        format!("x/hand/{ty}/{hash}"),
        format!("-1/hand/{ty}/{hash}"),
        format!("+1/hand/{ty}/{hash}"),
        format!("4294967296/hand/{ty}/{hash}"),
        format!("0/hand/{ty}/*"),
        format!("0/hand/*/{hash}"),
        format!("0/*/{ty}/{hash}"),
        format!("0//hand/{ty}/{hash}"),
        format!("0/hand/{ty}/RIHS01_00"),
        format!("0/hand/{ty}/{}", hash.to_uppercase()),
        format!("0/hand/geometry_msgs::srv::dds_::PoseStamped_/{hash}"),
        format!("0/hand/geometry_msgs::msg::dds_::PoseStamped/{hash}"),
        format!("@ros2_lv/0/hand/{ty}/{hash}"),
    ] {
        assert_eq!(parse_key(&bad), None, "{bad}");
    }
}

#[test]
fn attachments() {
    let gid: [u8; 16] = std::array::from_fn(|i| i as u8);
    let bytes = rmw_attachment(5, -2, gid);
    // zenoh-ext's serializer of (i64 5, i64 -2, [u8; 16]) as zenoh-cpp writes a std::array,
    // from eclipse-zenoh 1.10.2's `zenoh.ext.z_serialize` in Python.
    assert_eq!(
        hex(&bytes),
        "0500000000000000feffffffffffffff10000102030405060708090a0b0c0d0e0f"
    );
    let parsed = parse_rmw_attachment(&bytes).unwrap();
    assert_eq!(
        parsed,
        RmwAttachment {
            sequence_number: 5,
            source_timestamp_ns: -2,
            source_gid: gid
        }
    );
    let mut longer = bytes.clone();
    longer.extend_from_slice(b"later");
    assert_eq!(parse_rmw_attachment(&longer), Ok(parsed));
    for cut in 0..bytes.len() {
        assert!(
            matches!(
                parse_rmw_attachment(&bytes[..cut]),
                Err(Ros2Error::AttachmentTruncated { got, .. }) if got == cut
            ),
            "{cut}"
        );
    }
    let mut wrong = bytes.clone();
    wrong[16] = 24; // Humble's RMW_GID_STORAGE_SIZE
    assert_eq!(
        parse_rmw_attachment(&wrong),
        Err(Ros2Error::AttachmentGid(24))
    );
    // A GID length as a runaway LEB128 number.
    let mut runaway = bytes[..16].to_vec();
    runaway.extend_from_slice(&[0xff; 11]);
    assert_eq!(
        parse_rmw_attachment(&runaway),
        Err(Ros2Error::AttachmentVarint)
    );
    // A non-minimal LEB128 16 is still 16.
    let mut wide = bytes[..16].to_vec();
    wide.extend_from_slice(&[0x90, 0x00]);
    wide.extend_from_slice(&gid);
    assert_eq!(parse_rmw_attachment(&wide).unwrap().source_gid, gid);
}
