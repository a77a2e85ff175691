"""Stands in for a ROS 2 node on rmw_zenoh: publishes a geometry_msgs/PoseStamped stream (or, with
--tf CHILD, a tf2_msgs/TFMessage stream holding CHILD's transform) on the key rmw_zenoh (Jazzy)
uses, with rmw_zenoh's attachment, and writes every published sample to --out so a test can
compare what was recorded with what was published.

Independent of the Rust code on purpose: the messages are serialized by rosbags (ROS2_JAZZY
typestore), the key and the attachment built here from rmw_zenoh's source:
- key (rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, TopicInfo): ``<domain>/<topic without its
  leading slash>/<pkg>::msg::dds_::<Name>_/<RIHS01 type hash>``; the hashes are the real ones
  of ROS 2 Jazzy (rosbags' ``hash_rihs01``);
- attachment (rmw_zenoh_cpp/src/detail/attachment_helpers.cpp, serialize_to_zbytes): zenoh-ext
  serialization of the sequence number (i64 LE), the source timestamp (i64 LE, UNIX ns) and the
  16-byte GID as zenoh-cpp writes a std::array: LEB128 length (0x10) then the bytes. 33 bytes.

The path is a function of the sample's scheduled time t = i / rate (s):
- line: from (0.1, 0, 0.3) along x at 0.2 m/s, identity orientation;
- circle: centre (0.4, 0, 0.3), radius 0.1 m, 1 rad/s in the xy plane, yaw = t.

    ros2_publish.py --connect tcp/127.0.0.1:PORT --topic /hand --rate 100 --seconds 3 \\
        [--domain 0] [--tf CHILD] [--path line|circle] --out PUBLISHED.json
    ros2_publish.py --listen tcp/127.0.0.1:PORT ...   (a zenoh peer the recorder connects to)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import struct
import sys
import time
from pathlib import Path

import zenoh
from rosbags.typesys import Stores, get_typestore

TYPES = {
    "geometry_msgs/msg/PoseStamped": "geometry_msgs::msg::dds_::PoseStamped_",
    "tf2_msgs/msg/TFMessage": "tf2_msgs::msg::dds_::TFMessage_",
}
TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
GID_LEN = 16
# A transform of another frame published before CHILD's in every TFMessage, so that a reader
# must pick the child frame, not the first transform.
DECOY_CHILD = "decoy"


def topic_chunks(topic: str) -> str:
    """The topic without its leading slash, refused unless a ROS 2 topic name."""
    if not topic.startswith("/") or not all(TOKEN.fullmatch(t) for t in topic[1:].split("/")):
        raise SystemExit(
            f"{topic!r} is not a ROS 2 topic name (/ then parts of [A-Za-z0-9_], none starting with a digit)"
        )
    return topic[1:]


def rmw_attachment(sequence: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    assert len(gid) == GID_LEN
    return struct.pack("<qqB", sequence, source_timestamp_ns, GID_LEN) + gid


def path_pose(path: str, t: float) -> tuple[list[float], list[float]]:
    """Position and orientation [x, y, z, w] at scheduled time t."""
    if path == "line":
        return [0.1 + 0.2 * t, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]
    return [0.4 + 0.1 * math.cos(t), 0.1 * math.sin(t), 0.3], [0.0, 0.0, math.sin(t / 2), math.cos(t / 2)]


class Messages:
    """rosbags' message classes of ROS 2 Jazzy and the serializer."""

    def __init__(self):
        self.store = get_typestore(Stores.ROS2_JAZZY)
        t = self.store.types
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.Point, self.Quaternion = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        self.Pose, self.PoseStamped = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/PoseStamped"]
        self.Vector3, self.Transform = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Transform"]
        self.TransformStamped, self.TFMessage = t["geometry_msgs/msg/TransformStamped"], t["tf2_msgs/msg/TFMessage"]

    def header(self, stamp_ns: int, frame_id: str):
        stamp = self.Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return self.Header(stamp=stamp, frame_id=frame_id)

    def pose_stamped(self, stamp_ns: int, frame_id: str, p: list[float], q: list[float]) -> bytes:
        pose = self.Pose(
            position=self.Point(x=p[0], y=p[1], z=p[2]), orientation=self.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
        )
        msg = self.PoseStamped(header=self.header(stamp_ns, frame_id), pose=pose)
        return bytes(self.store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))

    def transform(self, stamp_ns: int, frame_id: str, child: str, p: list[float], q: list[float]):
        transform = self.Transform(
            translation=self.Vector3(x=p[0], y=p[1], z=p[2]), rotation=self.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
        )
        return self.TransformStamped(header=self.header(stamp_ns, frame_id), child_frame_id=child, transform=transform)

    def tf_message(self, stamp_ns: int, frame_id: str, child: str, p: list[float], q: list[float]) -> bytes:
        decoy = self.transform(stamp_ns, frame_id, DECOY_CHILD, [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0])
        msg = self.TFMessage(transforms=[decoy, self.transform(stamp_ns, frame_id, child, p, q)])
        return bytes(self.store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))


def session_config(args) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    else:
        config.insert_json5("mode", '"peer"')
        config.insert_json5("listen/endpoints", json.dumps([args.listen]))
    return config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--connect", help="a zenoh endpoint to connect to as a client (tcp/127.0.0.1:PORT)")
    where.add_argument("--listen", help="a zenoh endpoint to listen on as a peer (tcp/127.0.0.1:PORT)")
    ap.add_argument("--topic", required=True, help="the ROS 2 topic, e.g. /hand")
    ap.add_argument("--rate", type=float, default=100.0, help="samples per second")
    ap.add_argument("--seconds", type=float, default=3.0, help="how long to publish")
    ap.add_argument("--domain", type=int, default=0, help="the ROS domain id")
    ap.add_argument("--tf", metavar="CHILD", help="publish TFMessages holding CHILD's transform instead of PoseStamped")
    ap.add_argument("--path", choices=["line", "circle"], default="line")
    ap.add_argument("--frame-id", default="world", help="the header's frame_id")
    ap.add_argument(
        "--wait-subscriber", type=float, default=5.0, help="seconds to wait for a matching subscriber first"
    )
    ap.add_argument("--out", required=True, type=Path, help="where to write the published samples (JSON)")
    args = ap.parse_args(argv)
    if not (args.rate > 0 and args.seconds > 0 and args.domain >= 0):
        ap.error("--rate and --seconds must be positive, --domain not negative")

    ros_type = "tf2_msgs/msg/TFMessage" if args.tf else "geometry_msgs/msg/PoseStamped"
    messages = Messages()
    key = f"{args.domain}/{topic_chunks(args.topic)}/{TYPES[ros_type]}/{messages.store.hash_rihs01(ros_type)}"
    gid = os.urandom(GID_LEN)
    count = max(1, round(args.rate * args.seconds))
    samples = []
    with zenoh.open(session_config(args)) as session:
        publisher = session.declare_publisher(key)
        deadline = time.monotonic() + args.wait_subscriber
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = publisher.matching_status.matching
        # rosbags builds its serializer on first use (a few hundred ms): not inside the stream.
        messages.pose_stamped(0, args.frame_id, *path_pose(args.path, 0.0))
        messages.tf_message(0, args.frame_id, args.tf or "x", *path_pose(args.path, 0.0))
        start = time.monotonic()
        for i in range(count):
            t = i / args.rate
            delay = start + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            position, orientation = path_pose(args.path, t)
            stamp_ns = time.time_ns()
            if args.tf:
                payload = messages.tf_message(stamp_ns, args.frame_id, args.tf, position, orientation)
            else:
                payload = messages.pose_stamped(stamp_ns, args.frame_id, position, orientation)
            publisher.put(payload, attachment=rmw_attachment(i + 1, stamp_ns, gid))
            samples.append(
                {"sequence": i + 1, "t": t, "stamp_ns": stamp_ns, "position": position, "orientation": orientation}
            )
        # Let the last samples leave before the session closes.
        time.sleep(0.2)
        publisher.undeclare()

    record = {
        "key": key,
        "domain": args.domain,
        "topic": args.topic,
        "type": ros_type,
        "tf_child": args.tf,
        "frame_id": args.frame_id,
        "path": args.path,
        "rate": args.rate,
        "gid_hex": gid.hex(),
        "matched_subscriber": matched,
        "samples": samples,
    }
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(args.out)
    print(f"published {len(samples)} samples on {key} (subscriber matched: {matched})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
