"""`Client.record`, which runs the Rust recorder (`skill record --json`, docs/recording.md) and
reads its JSON: bad sources and arguments refused with the recorder's words (InvalidInput),
then live on loopback with the real trainer, from poses the tests publish themselves: ROS 2
PoseStamped and TFMessage in CDR (rosbags, on rmw_zenoh's keys), named FramePose streams with
fixed, still and moving frames, a smoothed stream against its known derivatives, and the
failures: a silent source and one whose every sample is refused (NoSamples), a gap and sources
that do not overlap (RecordingRefused); Ctrl-C ends a recording and keeps the demo."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import REPO

import skillspring as ss
from skillspring import record as rec

PUBLISHER = REPO / "tests" / "python" / "ros2_publish.py"
GOLDEN = json.loads((REPO / "proto" / "golden" / "ros2_pose_stamped.json").read_text())
MS = 1_000_000
SYNTAX = "stream:NAME"


def ros2_publish():
    """The stand-in ROS 2 node, as a module (its rosbags message builders)."""
    spec = importlib.util.spec_from_file_location("ros2_publish", PUBLISHER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def yaw_quaternion(yaw: float) -> tuple:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def rz(yaw: float) -> np.ndarray:
    """The rotation about z by ``yaw``, written out (the reference for every matrix here)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---- sources and arguments ----


def test_every_kind_parses_prints_back_and_has_its_key():
    for s in ["stream:box", "ros2:/mocap/hand", "ros2:/tf#right_hand", "robot:arm1/1"]:
        assert str(rec.PoseSource.parse(s)) == s
    fixed = rec.PoseSource.parse("fixed:0.5,0,0.4")
    assert fixed.pose == rec.Pose((0.5, 0.0, 0.4), (0.0, 0.0, 0.0, 1.0))
    turned = rec.PoseSource.parse("fixed:1,2,3,0,0,0.7071068,0.7071068").pose
    assert abs(turned.orientation[2] - math.sqrt(0.5)) < 1e-12
    assert rec.PoseSource.parse(str(rec.PoseSource("fixed", pose=turned))).pose == turned
    keys = ss.Keys("lab")
    assert rec.PoseSource.parse("stream:box").key(keys, 0) == "lab/poses/box"
    assert rec.PoseSource.parse("robot:arm/1").key(keys, 0) == "lab/joint/arm/effector/1"
    # ros2::topic_key_any_type: <domain>/<topic without its leading slash>/*/* (any type, any hash).
    assert rec.PoseSource.parse("ros2:/mocap/hand").key(keys, 7) == "7/mocap/hand/*/*"
    assert rec.PoseSource.parse("ros2:/tf#hand").key(keys, 0) == "0/tf/*/*"
    assert rec.PoseSource.parse("fixed:1").key(keys, 0) is None


@pytest.mark.parametrize("text", [
    # proto/src/sources.rs's list...
    "box", "stream:", "stream:a/b", "stream:*", "ros2:topic", "ros2:/a#", "ros2:/a*b", "robot:arm",
    "robot:arm/x", "robot:arm/99", "robot:a*/1", "fixed:", "fixed:1,2,3,4", "fixed:1,2,nan",
    "fixed:0,0,0,0,0,0,2", "mocap:box",
    # ...and what Python's parsers would let through where Rust's do not.
    "stream:box\n", "stream:..", "robot:arm/\u0661", "robot:arm/ 1", "fixed:1_0", "fixed:1,2,3,4,5",
    "ros2:/1hand", "ros2:/h\u00e9", "ros2:/hand/", "ros2://hand", "ros2:/" + "a" * 255, "robot:arm/2",
])  # fmt: skip
def test_bad_sources_are_refused_with_the_syntax(text):
    """By PoseSource, and by the recorder that Client.record runs."""
    with pytest.raises(ss.InvalidInput) as e:
        rec.PoseSource.parse(text)
    assert SYNTAX in str(e.value), str(e.value)
    with ss.Client(None) as c, pytest.raises(ss.InvalidInput) as e:
        c.record(text, seconds=1, progress=False)
    assert SYNTAX in str(e.value), str(e.value)


def test_bad_arguments_are_refused_by_the_recorder_before_it_records():
    ok = {"seconds": 1.0}
    with ss.Client(None) as c:
        for kwargs, words in [
            ({"seconds": 0}, "seconds"), ({"seconds": 601}, "seconds"), ({"seconds": math.nan}, "seconds"),
            ({"seconds": None}, "seconds"), ({**ok, "rate": 0.5}, "rate"), ({**ok, "rate": 2000}, "rate"),
            ({**ok, "max_gap_ms": 0}, "gap"), ({**ok, "smooth": -1}, "smoothing"),
            ({**ok, "ros_domain": -1}, "ros-domain"), ({**ok, "ros_domain": 1.5}, "ros-domain"),
            ({**ok, "frames": {"a b": "fixed:1"}}, "frame"), ({**ok, "frames": ["goal"]}, "NAME=SOURCE"),
            ({**ok, "frames": ["g=fixed:1", "g=fixed:2"]}, "twice"), ({**ok, "frames": {"goal": "mocap:box"}}, "goal"),
            ({**ok, "frames": "goal=fixed:1"}, "not one string"), ({**ok, "input": 3}, "not a source"),
        ]:  # fmt: skip
            with pytest.raises(ss.InvalidInput, match=words):
                c.record("stream:hand", progress=False, **kwargs)


# ---- live, on loopback ----


def matched(publisher, seconds: float = 15) -> bool:
    """Whether the recorder's subscriber matched ``publisher`` within ``seconds``."""
    deadline = time.monotonic() + seconds
    while not publisher.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    return publisher.matching_status.matching


def client_session(endpoint: str) -> zenoh.Session:
    """The test's own zenoh session, a client of the trainer's (no multicast scouting)."""
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


def interpolate(stamps, positions, at):
    """``positions`` (captured at integer ``stamps``, ns) read linearly at the times ``at`` (ns);
    times relative to the first stamp, so that no float holds a UNIX time in ns (256 ns apart)."""
    t0 = int(np.min(stamps))
    rel = (np.asarray(stamps, dtype=np.int64) - t0).astype(np.float64)
    at = (np.asarray(at, dtype=np.int64) - t0).astype(np.float64)
    return np.stack([np.interp(at, rel, positions[:, r]) for r in range(positions.shape[1])], axis=1)


def start_on_published(x0, stamps, positions) -> int:
    """The demo's first tick: the capture time of the published sample its first row is."""
    first = int(np.argmin(np.linalg.norm(positions - x0, axis=1)))
    assert np.linalg.norm(positions[first] - x0) < 1e-9, "the demo does not start on a published sample"
    return int(stamps[first])


def tick_times(start: int, n: int, rate: float) -> np.ndarray:
    """UNIX ns of the ticks (as Python ints, then int64: exact)."""
    return np.array([start + round(k * 1e9 / rate) for k in range(n)], dtype=np.int64)


def against_published(x, rate, stamps, positions) -> float:
    """The largest distance (m) between the demo and the published path read at its ticks."""
    ticks = tick_times(start_on_published(x[0], stamps, positions), len(x), rate)
    assert ticks[-1] <= np.max(stamps), "the demo runs past the last published sample"
    return float(np.max(np.linalg.norm(x - interpolate(stamps, positions, ticks), axis=1)))


class Ros2Node:
    """``ros2_publish.py``'s node in a thread of the test (bounded): its rosbags messages, its
    rmw_zenoh key and attachment, its path; it waits for a matching subscriber, then publishes
    ``count`` samples at 100 Hz stamped with its clock when sent. In the test's process so that
    the recording's window does not depend on how long a new interpreter takes to import rosbags
    on a busy host."""

    def __init__(self, endpoint: str, topic: str, child: str | None, count: int = 200):
        node = ros2_publish()
        self.node, self.messages, self.child, self.count = node, node.Messages(), child, count
        ros_type = "tf2_msgs/msg/TFMessage" if child else "geometry_msgs/msg/PoseStamped"
        self.key = f"0/{node.topic_chunks(topic)}/{node.TYPES[ros_type]}/{self.messages.store.hash_rihs01(ros_type)}"
        # rosbags builds its serializers on first use: not inside the stream.
        self.serialize(0, [0.0] * 3, [0.0, 0.0, 0.0, 1.0])
        self.session = client_session(endpoint)
        self.publisher = self.session.declare_publisher(self.key)
        self.samples, self.matched = [], False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def serialize(self, stamp, p, q) -> bytes:
        if self.child:
            return self.messages.tf_message(stamp, "world", self.child, p, q)
        return self.messages.pose_stamped(stamp, "world", p, q)

    def run(self):
        self.matched = matched(self.publisher)
        gid = bytes(range(16))
        begun = time.monotonic()
        for i in range(self.count):
            delay = begun + i / 100 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            position, orientation = self.node.path_pose("circle", i / 100)
            stamp = time.time_ns()
            self.publisher.put(self.serialize(stamp, position, orientation),
                               attachment=self.node.rmw_attachment(i + 1, stamp, gid))  # fmt: skip
            self.samples.append((stamp, position))

    def close(self):
        self.thread.join(60)
        self.publisher.undeclare()
        self.session.close()


@pytest.mark.parametrize("tf_child", [None, "right_hand"])
def test_a_ros2_stream_from_rosbags_is_recorded_within_1_mm(trainer, tf_child):
    source = "ros2:/pyrec/hand" + (f"#{tf_child}" if tf_child else "")
    # The node waits for our subscriber (declared as record starts), then publishes 2 s. Its
    # stamps are its clock when it sends, so a busy host stalling it makes gaps in them: bounded
    # at 1 s here (the bound itself is tested above), the truth being the samples it did send.
    node = Ros2Node(trainer.endpoint, "/pyrec/hand", tf_child)
    try:
        with ss.Client(trainer.endpoint) as c:
            demo = c.record(source, {"table": "fixed:0.4,0,0.3"}, seconds=5, max_gap_ms=1000, progress=False)
    finally:
        node.close()
    assert node.matched, "Client.record's subscription was never matched"
    stamps = np.array([s for s, _ in node.samples], dtype=np.int64)
    positions = np.array([p for _, p in node.samples])
    error = against_published(demo.x, 100.0, stamps, positions)
    print(f"Client.record from ROS 2 {'TFMessage' if tf_child else 'PoseStamped'}: {len(stamps)} published, "
          f"demo of {len(demo.x)} samples, max distance to the published path {error * 1000:.6f} mm")  # fmt: skip
    assert error < 1e-3, f"the demo is {error * 1000:.3f} mm from the published path"
    assert len(demo.x) >= 180, f"{len(demo.x)} samples of 200 published"
    assert demo.q is None, "no orientation unless asked"
    (table,) = demo.frames
    assert not table.moving and table.b.tolist() == [0.4, 0.0, 0.3] and np.array_equal(table.A, np.eye(3))


def test_a_ros2_pose_stamped_s_orientation_is_recorded_when_asked(trainer):
    """``orientation=True``: the demo's q is the published quaternions slerped onto its ticks."""
    node = Ros2Node(trainer.endpoint, "/pyrec/turning", None)
    try:
        with ss.Client(trainer.endpoint) as c:
            demo = c.record("ros2:/pyrec/turning", {"table": "fixed:0.4,0,0.3"}, seconds=5, max_gap_ms=1000,
                            orientation=True, progress=False)  # fmt: skip
    finally:
        node.close()
    assert node.matched, "Client.record's subscription was never matched"
    stamps = np.array([s for s, _ in node.samples], dtype=np.int64)
    positions = np.array([p for _, p in node.samples])
    # ros2_publish's circle turns about z by its scheduled time: sample i is at yaw i / 100.
    yaws = np.arange(len(stamps), dtype=np.float64)[:, None] / 100
    ticks = tick_times(start_on_published(demo.x[0], stamps, positions), len(demo.x), 100.0)
    yaw = interpolate(stamps, yaws, ticks)[:, 0]
    want = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    assert demo.q is not None and demo.q.shape == (len(demo.x), 4)
    assert np.allclose(np.linalg.norm(demo.q, axis=1), 1.0, atol=1e-9)
    # The angle between each q and the published orientation at its tick, q and -q alike.
    off = 2 * np.arccos(np.clip(np.abs(np.sum(demo.q * want, axis=1)), 0.0, 1.0))
    print(f"Client.record(orientation=True) from ROS 2 PoseStamped: {len(demo.q)} samples, "
          f"worst {np.degrees(off.max()):.2e} deg from the published orientation")  # fmt: skip
    assert off.max() < 1e-4, f"q is {off.max()} rad from the published orientation"


def recorded(endpoint: str, publishers: list, *sources, **kwargs) -> ss.Demo:
    """``Client.record`` of ``sources`` (hand, frames, input) while ``publishers`` send; each
    is closed (its thread joined) after."""
    try:
        with ss.Client(endpoint) as c:
            return c.record(*sources, progress=False, **kwargs)
    finally:
        for p in publishers:
            p.close()


class StreamPublisher:
    """FramePose streams on ``<prefix>/poses/NAME`` from the test's own zenoh session (a thread,
    bounded): at 100 Hz wall time, capture times on a 10 ms grid with +-2 ms of jitter, every
    tenth pair sent in swapped order and every 25th sample twice (a replay)."""

    def __init__(self, endpoint: str, poses, seconds: float, delay: float = 0.0):
        self.session = client_session(endpoint)
        enc = zenoh.Encoding(ss.wire.FramePose.encoding())
        self.poses = poses  # name -> f(seconds) -> (A, b)
        self.publishers = {n: self.session.declare_publisher(ss.Keys().pose(n), encoding=enc) for n in poses}
        self.sent: dict = {n: [] for n in poses}
        self.seconds, self.delay = seconds, delay
        self.go = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        if not self.go.wait(30):
            return
        time.sleep(self.delay)
        base = time.time_ns()
        held = None
        begun = time.monotonic()
        for i in range(round(self.seconds * 100)):
            captured = base + i * 10 * MS + ((i * 7919) % 5 - 2) * MS
            batch = []
            for name, f in self.poses.items():
                A, b = f((captured - base) / 1e9)
                payload = ss.wire.encode(ss.wire.FramePose(np.asarray(A).reshape(-1), np.asarray(b, dtype=float), captured))
                self.sent[name].append((captured, np.asarray(A), np.asarray(b, dtype=float)))
                batch.append((name, payload))
            if i % 10 == 3:
                held = batch  # sent after the next one
            else:
                for name, payload in batch + (held or []):
                    self.publishers[name].put(payload)
                    if i % 25 == 0:
                        self.publishers[name].put(payload)
                held = None
            delay = begun + (i + 1) / 100 - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def close(self):
        self.go.set()
        self.thread.join(60)
        for p in self.publishers.values():
            p.undeclare()
        self.session.close()

    def series(self, name):
        s = sorted(self.sent[name], key=lambda x: x[0])
        return (np.array([c for c, _, _ in s], dtype=np.int64), np.array([A for _, A, _ in s]),
                np.array([b for _, _, b in s]))  # fmt: skip


def hand_path(t):
    return rz(t), [0.4 + 0.1 * math.cos(t), 0.1 * math.sin(t), 0.3]


def cup_path(t):
    return rz(0.2 + 1.5 * t), [0.1 + 0.2 * t, -0.1, 0.05]


def box_path(t):
    return rz(0.3), [0.6, 0.2, 0.1]


def test_named_streams_with_fixed_still_and_moving_frames(trainer):
    pub = StreamPublisher(trainer.endpoint, {"pyhand": hand_path, "pycup": cup_path, "pybox": box_path}, 2.0, 1.0)
    pub.go.set()
    demo = recorded(trainer.endpoint, [pub], "stream:pyhand",
                    {"table": "fixed:0.4,0,0.3,0,0,0.6,0.8", "box": "stream:pybox", "cup": "stream:pycup"},
                    "stream:pybox", seconds=4, rate=50)  # fmt: skip
    rate = 50.0
    stamps, _, hand_b = pub.series("pyhand")
    start = start_on_published(demo.x[0], stamps, hand_b)
    ticks = tick_times(start, len(demo.x), rate)
    # Within 1 um: the recorder reads a tick between samples on UNIX ns as floats, as Rust does.
    x_error = float(np.max(np.linalg.norm(demo.x - interpolate(stamps, hand_b, ticks), axis=1)))
    assert x_error < 1e-6, x_error
    assert len(demo.x) >= 0.9 * 2.0 * rate, len(demo.x)
    table, box, cup = demo.frames
    # The fixed frame: constant, its rotation the yaw of (0, 0, 0.6, 0.8).
    assert not table.moving and table.b.tolist() == [0.4, 0.0, 0.3]
    assert np.allclose(table.A, rz(2 * math.atan2(0.6, 0.8)), atol=1e-15)
    # A sampled source that never moved is a constant frame; the input is its positions.
    assert not box.moving and np.allclose(box.A, rz(0.3), atol=1e-15) and box.b.tolist() == [0.6, 0.2, 0.1]
    assert demo.input.shape == (len(demo.x), 3) and np.all(demo.input == [0.6, 0.2, 0.1])
    # A moving one: a pose per tick, b read linearly and A by slerp (exact for a steady yaw).
    assert cup.A.shape == (len(demo.x), 3, 3) and cup.b.shape == (len(demo.x), 3)
    cup_t, _, cup_b = pub.series("pycup")
    base = int(cup_t[0]) + 2 * MS  # the first sample's jitter is -2 ms
    assert np.max(np.abs(cup.b - interpolate(cup_t, cup_b, ticks))) < 1e-6
    a_error = max(float(np.max(np.abs(cup.A[k] - rz(0.2 + 1.5 * int(ticks[k] - base) / 1e9)))) for k in range(len(ticks)))
    assert a_error < 1e-5, a_error
    # The README's way to the trainer: the recorded demo uploads, and comes back the same.
    with ss.Client(trainer.endpoint) as c:
        (id,) = c.add_demos("pyrecorded", ss.Demos(1 / rate, ["table", "box", "cup"], [demo]))
        back = c.demo("pyrecorded", id)
    assert np.array_equal(back.x, demo.x) and np.array_equal(back.input, demo.input)
    assert np.array_equal(back.frames[2].A, cup.A) and np.array_equal(back.frames[0].b, table.b)
    print(f"Client.record of streams: demo of {len(demo.x)} samples at 50 Hz, hand {x_error:.2e} m from the "
          f"published samples, the moving frame's rotation {a_error:.2e} from Rz(yaw(t))")  # fmt: skip


def quadratic_path(t):
    """x = 0.4 + 0.3 t^2: dx = 0.6 t, ddx = 0.6."""
    return np.eye(3), [0.4 + 0.3 * t * t, 0.1, 0.2]


def test_a_smoothed_recording_has_the_local_fit_s_derivatives(trainer):
    """A quadratic path: the fit reproduces it, so ddx is its 0.6 m/s^2 and dx^2 = 1.2 (x - 0.4)
    at every tick (t unknown to the test: eliminated)."""
    pub = StreamPublisher(trainer.endpoint, {"pysmooth": quadratic_path}, 2.0, 0.5)
    pub.go.set()
    demo = recorded(trainer.endpoint, [pub], "stream:pysmooth", seconds=3.5, smooth=0.1)
    x, dx, ddx = demo.x[:, 0], demo.dx[:, 0], demo.ddx[:, 0]
    ddx_error = float(np.max(np.abs(ddx - 0.6)))
    dx_error = float(np.max(np.abs(dx * dx - 1.2 * (x - 0.4))))
    print(f"smoothed: {len(x)} ticks, ddx within {ddx_error:.2e} m/s^2 of 0.6, dx^2 within {dx_error:.2e} of 1.2 (x - 0.4)")
    assert len(x) >= 150, len(x)
    assert ddx_error < 0.02 and dx_error < 1e-3, (ddx_error, dx_error)
    assert np.max(np.abs(demo.dx[:, 1:])) < 1e-9 and np.allclose(demo.x[:, 1:], [0.1, 0.2], rtol=0, atol=1e-12)


class Burst:
    """Payloads put on one key from the test's session once the recorder subscribes (a thread,
    bounded: 15 s for the subscriber, 5 ms between samples)."""

    def __init__(self, endpoint: str, key: str, payloads: list, encoding: str | None = None):
        self.session = client_session(endpoint)
        kwargs = {} if encoding is None else {"encoding": zenoh.Encoding(encoding)}
        self.publisher = self.session.declare_publisher(key, **kwargs)
        self.payloads, self.matched = payloads, False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        self.matched = matched(self.publisher)
        for payload in self.payloads:
            self.publisher.put(payload)
            time.sleep(0.005)

    def close(self):
        self.thread.join(30)
        self.publisher.undeclare()
        self.session.close()


def frame_poses(xs_at: dict) -> list:
    """FramePose payloads at the capture times (ns) of ``xs_at``, the position (x, 0, 0)."""
    return [ss.wire.encode(ss.wire.FramePose(np.eye(3).reshape(-1), np.array([x, 0.0, 0.0]), t))
            for t, x in xs_at.items()]  # fmt: skip


def test_a_source_whose_every_sample_is_refused_is_no_samples_saying_why(trainer):
    """A TFMessage read without #CHILD: every sample refused, and the exception says so."""
    tf = bytes.fromhex(GOLDEN["tf_message"]["cdr_hex"])
    key = f"0/pytf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_{'0' * 64}"
    burst = Burst(trainer.endpoint, key, [tf] * 20)
    with pytest.raises(ss.NoSamples) as raised:
        recorded(trainer.endpoint, [burst], "ros2:/pytf", seconds=1.5)
    e = raised.value
    assert burst.matched and isinstance(e, ss.NoReply), repr(e)
    assert "0 samples received" in str(e) and "20 samples were refused, the last: " in str(e), str(e)
    assert "child frame" in str(e), str(e)
    assert e.label == "hand (ros2:/pytf)" and e.key == "0/pytf/*/*" and e.got == 0 and e.timeout == 1.5


def test_a_gap_and_sources_that_do_not_overlap_are_recording_refused(trainer):
    base = time.time_ns()
    # 100 samples 10 ms apart but for 30 of them: 310 ms without a sample, from 0.39 s.
    gapped = {base + i * 10 * MS: i / 100 for i in range(100) if not 40 <= i < 70}
    enc = ss.wire.FramePose.encoding()
    with pytest.raises(ss.RecordingRefused, match=r"hand \(stream:pygap\): no sample for 310 ms from 0.390 s") as e:
        recorded(trainer.endpoint, [Burst(trainer.endpoint, ss.Keys().pose("pygap"), frame_poses(gapped), enc)],
                 "stream:pygap", seconds=1.5)  # fmt: skip
    assert isinstance(e.value, ValueError)
    # With the bound raised, the same samples are one demo.
    demo = recorded(trainer.endpoint, [Burst(trainer.endpoint, ss.Keys().pose("pygap"), frame_poses(gapped), enc)],
                    "stream:pygap", seconds=1.5, max_gap_ms=400)  # fmt: skip
    assert len(demo.x) == 100, len(demo.x)
    # The hand from 0 to 0.5 s, the box from 1 s to 1.5 s.
    early = {base + i * 10 * MS: i / 100 for i in range(50)}
    late = {base + (100 + i) * 10 * MS: 1.0 for i in range(50)}
    with pytest.raises(ss.RecordingRefused, match="do not overlap"):
        recorded(trainer.endpoint, [Burst(trainer.endpoint, ss.Keys().pose("pyearly"), frame_poses(early), enc),
                                    Burst(trainer.endpoint, ss.Keys().pose("pylate"), frame_poses(late), enc)],
                 "stream:pyearly", {"box": "stream:pylate"}, seconds=1.5)  # fmt: skip


def test_ctrl_c_ends_a_recording_and_keeps_the_demo(trainer):
    """SIGINT to this process (as Ctrl-C in a terminal) while a 30 s recording runs: the
    recorder is told, ends, and the demo of what arrived is returned."""
    pub = StreamPublisher(trainer.endpoint, {"pyctrlc": hand_path}, 5.0)
    hand = pub.publishers["pyctrlc"]

    def interrupt():
        matched(hand)
        pub.go.set()
        time.sleep(1.5)
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Thread(target=interrupt, daemon=True)
    timer.start()
    begun = time.monotonic()
    try:
        with ss.Client(trainer.endpoint) as c:
            demo = c.record("stream:pyctrlc", seconds=30, progress=False)
        took = time.monotonic() - begun
    finally:
        timer.join(20)
        pub.close()
    print(f"Ctrl-C: the recording ended after {took:.1f} s of 30 with a demo of {len(demo.x)} samples")
    # About 1.5 s of 100 Hz poses: far fewer than 30 s would hold.
    assert 50 <= len(demo.x) < 1000, len(demo.x)


def test_a_silent_source_is_no_samples_naming_its_key():
    with ss.Client(None) as c:
        with pytest.raises(ss.NoSamples, match=r"hand \(ros2:/nobody\): 0 samples received.*5/nobody/\*/\*"):
            c.record("ros2:/nobody", seconds=0.3, ros_domain=5, progress=False)
        with pytest.raises(ss.InvalidInput, match="seconds"):
            c.record("stream:hand", seconds=0, progress=False)
