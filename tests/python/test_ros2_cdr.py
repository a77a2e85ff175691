"""The ROS 2 bytes of proto/golden/ros2_pose_stamped.json, which the Rust module
(proto/src/ros2.rs) writes by hand from the CDR spec, checked against rosbags (an independent
CDR implementation, ROS2_JAZZY typestore) and zenoh-ext's serializer; then ros2_publish.py on
loopback, received by a plain zenoh subscriber."""

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = json.loads((ROOT / "proto" / "golden" / "ros2_pose_stamped.json").read_text())
PUBLISH = Path(__file__).resolve().parent / "ros2_publish.py"

sys.path.insert(0, str(PUBLISH.parent))
import ros2_publish  # noqa: E402

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def header(h):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=h["stamp"]["sec"], nanosec=h["stamp"]["nanosec"]),
        frame_id=h["frame_id"],
    )


def quaternion(q):
    return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def pose_stamped(m):
    p = m["pose"]["position"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]), orientation=quaternion(m["pose"]["orientation"])
    )
    return T["geometry_msgs/msg/PoseStamped"](header=header(m["header"]), pose=pose)


def tf_message(m):
    transforms = []
    for t in m["transforms"]:
        v = t["translation"]
        transform = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2]), rotation=quaternion(t["rotation"])
        )
        transforms.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(t["header"]), child_frame_id=t["child_frame_id"], transform=transform
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=transforms)


@pytest.mark.parametrize("name,build", [("pose_stamped", pose_stamped), ("tf_message", tf_message)])
def test_rosbags_writes_the_golden_bytes(name, build):
    golden = GOLDEN[name]
    ours = bytes.fromhex(golden["cdr_hex"])
    theirs = bytes(STORE.serialize_cdr(build(golden["message"]), golden["type"]))
    assert theirs.hex() == ours.hex()
    # And reads them back to the same message.
    back = STORE.deserialize_cdr(ours, golden["type"])
    assert bytes(STORE.serialize_cdr(back, golden["type"])) == ours


def test_type_hashes_are_jazzy_rihs01():
    for ros_type, rihs in GOLDEN["type_hashes"].items():
        assert STORE.hash_rihs01(ros_type) == rihs
    # The known hash of std_msgs/String (rmw_zenoh's chatter example) shows the computation is ROS's.
    assert STORE.hash_rihs01("std_msgs/msg/String").startswith("RIHS01_df668c740482bbd4")


def test_attachment_is_zenoh_ext_serialization():
    a = GOLDEN["rmw_attachment"]
    gid = bytes.fromhex(a["source_gid_hex"])
    ours = ros2_publish.rmw_attachment(a["sequence_number"], a["source_timestamp_ns"], gid)
    assert ours.hex() == a["hex"]
    # zenoh-ext writes a byte sequence as zenoh-cpp writes rmw_zenoh's std::array<uint8_t, 16>.
    theirs = zext.z_serialize((zext.Int64(a["sequence_number"]), zext.Int64(a["source_timestamp_ns"]), gid))
    assert theirs.to_bytes() == ours


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("tf", [None, "hand"])
def test_publisher_on_loopback(tmp_path, tf):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "published.json"
    args = [sys.executable, str(PUBLISH), "--listen", endpoint, "--topic", "/robot1/hand", "--rate", "50"]
    args += ["--seconds", "0.6", "--path", "circle", "--wait-subscriber", "10", "--out", str(out)]
    if tf:
        args += ["--tf", tf]
    proc = subprocess.Popen(args)
    received = []
    try:
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        # The publisher's session may not be listening yet: retry the connection for 10 s.
        deadline = time.monotonic() + 10
        while True:
            try:
                session = zenoh.open(config)
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        with session:
            sub = session.declare_subscriber(
                "0/robot1/hand/*/*",
                lambda s: received.append((str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes())),
            )
            assert proc.wait(30) == 0
            sub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    published = json.loads(out.read_text())
    assert published["matched_subscriber"]
    assert len(published["samples"]) == 30
    assert len(received) == 30
    ros_type = "tf2_msgs/msg/TFMessage" if tf else "geometry_msgs/msg/PoseStamped"
    dds = "tf2_msgs::msg::dds_::TFMessage_" if tf else "geometry_msgs::msg::dds_::PoseStamped_"
    for (key, payload, attachment), sample in zip(received, published["samples"]):
        assert key == f"0/robot1/hand/{dds}/{GOLDEN['type_hashes'][ros_type]}"
        assert payload[:4] == b"\x00\x01\x00\x00"
        msg = STORE.deserialize_cdr(payload, ros_type)
        if tf:
            assert [t.child_frame_id for t in msg.transforms] == [ros2_publish.DECOY_CHILD, tf]
            t = msg.transforms[1]
            stamp, p, q = t.header.stamp, t.transform.translation, t.transform.rotation
        else:
            stamp, p, q = msg.header.stamp, msg.pose.position, msg.pose.orientation
        assert stamp.sec * 1_000_000_000 + stamp.nanosec == sample["stamp_ns"]
        assert [p.x, p.y, p.z] == sample["position"]
        assert [q.x, q.y, q.z, q.w] == sample["orientation"]
        expected, _ = ros2_publish.path_pose("circle", sample["t"])
        assert math.dist(expected, sample["position"]) == 0.0
        seq, stamp_ns, n = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], zenoh.ZBytes(attachment))
        assert (seq, stamp_ns, len(n)) == (sample["sequence"], sample["stamp_ns"], 16)
