"""`Client.record` (``skillspring/record.py``), the Python twin of `skill record`: the pure parts
against references computed here (source syntax, ROS 2 CDR from rosbags and the golden file,
hostile payloads, slerp, the clock, the smoothing fit), then live on loopback with the real
trainer: a ROS 2 stream from ``tests/python/ros2_publish.py`` (rosbags), named streams with
fixed and moving frames, and one live stream recorded at once by `skill record` and
``Client.record``, the two demos compared."""

from __future__ import annotations

import importlib.util
import json
import math
import struct
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import BIN, REPO, wait_until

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


# ---- sources ----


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
    with pytest.raises(ss.InvalidInput) as e:
        rec.PoseSource.parse(text)
    assert SYNTAX in str(e.value), str(e.value)


def test_bad_arguments_are_refused_before_subscribing():
    keys = ss.Keys()
    ok = {"seconds": 1.0}
    for kwargs, words in [
        ({"seconds": 0}, "seconds"), ({"seconds": 601}, "seconds"), ({"seconds": math.nan}, "seconds"),
        ({"seconds": None}, "seconds"), ({**ok, "rate": 0.5}, "rate"), ({**ok, "rate": 2000}, "rate"),
        ({**ok, "max_gap_ms": 0}, "max_gap_ms"), ({**ok, "smooth": -1}, "smooth"),
        ({**ok, "ros_domain": -1}, "ros_domain"), ({**ok, "ros_domain": 1.5}, "ros_domain"),
    ]:  # fmt: skip
        with pytest.raises(ss.InvalidInput, match=words):
            rec.plan(keys, "stream:hand", **kwargs)
    for frames, words in [
        ({"a b": "fixed:1"}, "frame name"), (["goal"], "NAME=SOURCE"), (["g=fixed:1", "g=fixed:2"], "twice"),
        ({"goal": "mocap:box"}, "frame goal"), ("goal=fixed:1", "not one string"),
    ]:  # fmt: skip
        with pytest.raises(ss.InvalidInput, match=words):
            rec.plan(keys, "stream:hand", frames, **ok)
    p = rec.plan(keys, "stream:hand", ["goal=stream:box", "torso=fixed:0,0,0.4"], "stream:cup", **ok)
    assert [t.label for t in p.tracks] == ["hand", "frame goal", "frame torso", "input"]
    assert [t.key for t in p.tracks] == ["skill/poses/hand", "skill/poses/box", None, "skill/poses/cup"]
    assert p.frame_names == ["goal", "torso"] and p.max_gap_ns == 100 * MS


# ---- ROS 2 messages ----


def test_the_golden_bytes_decode_to_the_golden_messages():
    ps = GOLDEN["pose_stamped"]
    stamp, position, orientation, frame_id = rec.decode_ros2_pose(ps["type"], bytes.fromhex(ps["cdr_hex"]))
    m = ps["message"]
    assert stamp == m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nanosec"]
    assert list(position) == m["pose"]["position"] and frame_id == m["header"]["frame_id"]
    assert np.allclose(orientation, m["pose"]["orientation"], atol=1e-15)
    tf = GOLDEN["tf_message"]
    raw = bytes.fromhex(tf["cdr_hex"])
    for t in tf["message"]["transforms"]:
        stamp, position, orientation, _ = rec.decode_ros2_pose(tf["type"], raw, t["child_frame_id"])
        assert stamp == t["header"]["stamp"]["sec"] * 10**9 + t["header"]["stamp"]["nanosec"]
        assert list(position) == t["translation"] and list(orientation) == t["rotation"]
    assert rec.decode_ros2_pose(tf["type"], raw, "elbow") is None
    with pytest.raises(ss.ProtocolError, match="name the child frame"):
        rec.decode_ros2_pose(tf["type"], raw, None)


@pytest.mark.parametrize("little", [True, False])
def test_rosbags_messages_of_the_three_types_decode(little):
    node = ros2_publish()
    m = node.Messages()
    store = m.store
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.normal(size=3).tolist()
        q = rng.normal(size=4)
        q = (q / np.linalg.norm(q)).tolist()
        stamp = int(rng.integers(0, 2**31)) * 10**9 + int(rng.integers(0, 10**9))
        frame = "w" * int(rng.integers(0, 9))  # every string length, so every padding
        msg = m.PoseStamped(header=m.header(stamp, frame), pose=m.Pose(
            position=m.Point(x=p[0], y=p[1], z=p[2]), orientation=m.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))  # fmt: skip
        raw = bytes(store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped", little_endian=little))
        got = rec.decode_ros2_pose("geometry_msgs/msg/PoseStamped", raw)
        assert got[0] == stamp and list(got[1]) == p and got[3] == frame
        assert np.allclose(got[2], q, atol=1e-15)
        child = "c" * int(rng.integers(1, 9))
        ts = m.transform(stamp, frame, child, p, q)
        raw = bytes(store.serialize_cdr(ts, "geometry_msgs/msg/TransformStamped", little_endian=little))
        assert list(rec.decode_ros2_pose("geometry_msgs/msg/TransformStamped", raw)[1]) == p
        assert rec.decode_ros2_pose("geometry_msgs/msg/TransformStamped", raw, child + "x") is None
        raw = bytes(store.serialize_cdr(m.TFMessage(transforms=[m.transform(stamp, frame, "decoy", [9.0] * 3, q), ts]),
                                        "tf2_msgs/msg/TFMessage", little_endian=little))  # fmt: skip
        got = rec.decode_ros2_pose("tf2_msgs/msg/TFMessage", raw, child)
        assert got[0] == stamp and list(got[1]) == p


def ros2_track(child=None) -> rec.Track:
    source = rec.PoseSource.parse("ros2:/hand" + (f"#{child}" if child else ""))
    return rec.Track("hand", source, source.key(ss.Keys(), 0), 100 * MS, 1000)


def data_key(dds: str) -> str:
    return f"0/hand/{dds}/RIHS01_{'0' * 64}"


POSE_KEY = data_key("geometry_msgs::msg::dds_::PoseStamped_")
TF_KEY = data_key("tf2_msgs::msg::dds_::TFMessage_")


class FakeSample:
    """What a zenoh callback is handed (key_expr, encoding, payload.to_bytes())."""

    def __init__(self, key: str, payload, encoding: str = ""):
        self.key_expr, self.encoding = key, encoding
        self.payload = self
        self.raw = payload

    def to_bytes(self):
        if isinstance(self.raw, Exception):
            raise self.raw
        return self.raw


def test_hostile_ros2_payloads_are_counted_as_refused_and_never_raise():
    good = bytes.fromhex(GOLDEN["pose_stamped"]["cdr_hex"])
    tf = bytes.fromhex(GOLDEN["tf_message"]["cdr_hex"])
    le = lambda v: struct.pack("<d", v)  # noqa: E731

    def at(offset: int, patch: bytes) -> bytes:
        return good[:offset] + patch + good[offset + len(patch) :]

    hostile = {
        "truncated": [(POSE_KEY, good[:cut]) for cut in range(len(good))] + [(TF_KEY, tf[:cut]) for cut in range(len(tf))],
        "huge count": [(TF_KEY, b"\x00\x01\x00\x00" + struct.pack("<I", 1 << 31) + b"\x01" * 32)],
        "huge string": [(POSE_KEY, at(12, struct.pack("<I", 0xFFFFFFFF)))],
        "XCDR2": [(POSE_KEY, at(0, b"\x00\x07"))],
        "parameter list": [(POSE_KEY, at(0, b"\x00\x03"))],
        "no header": [(POSE_KEY, good[:3])],
        "over 64 KiB": [(POSE_KEY, good + bytes(64 * 1024))],
        "trailing": [(POSE_KEY, good + bytes(4))],
        "bad UTF-8": [(POSE_KEY, at(16, b"\xff"))],
        "NaN": [(POSE_KEY, at(4 + 32, le(math.nan)))],
        "infinite quaternion": [(POSE_KEY, at(4 + 72, le(math.inf)))],
        "quaternion 2 % off": [(POSE_KEY, at(4 + 72, le(0.8 * 1.02 + 0.0072)))],
        "negative stamp": [(POSE_KEY, at(4, struct.pack("<i", -1)))],
        "nanosec": [(POSE_KEY, at(8, struct.pack("<I", 10**9)))],
        "unknown type": [(data_key("std_msgs::msg::dds_::String_"), good)],
        "not a data key": [("0/hand/x/y", good)],
        "payload raises": [(POSE_KEY, RuntimeError("boom"))],
        "payload not bytes": [(POSE_KEY, None)],
    }
    for what, samples in hostile.items():
        track = ros2_track("tool")
        for key, payload in samples:
            track.on_sample(FakeSample(key, payload))  # raising here fails the test
        assert track.refused == len(samples) and track.samples == [], (what, track.refused, track.last_refusal)
        if what.startswith("huge"):
            # Refused on the claim itself, before anything is read or allocated for it.
            assert "claims" in track.last_refusal, track.last_refusal
    # What may pass: 3 bytes of padding, a quaternion 0.5 % off (normalised), the zero quaternion.
    track = ros2_track()
    for payload in [good + bytes(3), at(4 + 64, le(0.6 * 1.005)), at(4 + 64, le(0.0))[:-8] + le(0.0)]:
        track.on_sample(FakeSample(POSE_KEY, payload))
    assert track.refused == 0 and len(track.samples) == 3, track.last_refusal
    assert track.samples[2][1].orientation == (0.0, 0.0, 0.0, 1.0)
    for _, pose in track.samples:
        assert abs(sum(v * v for v in pose.orientation) - 1.0) < 1e-12
    # A TFMessage without the child frame holds no pose of the source: neither kept nor refused.
    track = ros2_track("elbow")
    track.on_sample(FakeSample(TF_KEY, tf))
    assert (track.refused, track.samples) == (0, [])


def test_frame_pose_samples_are_read_and_bad_ones_refused():
    source = rec.PoseSource.parse("stream:box")
    track = rec.Track("frame box", source, "skill/poses/box", 100 * MS, 3)
    enc = ss.wire.FramePose.encoding()
    a = rz(0.7)
    good = ss.wire.encode(ss.wire.FramePose(a.reshape(-1), np.array([0.1, 0.2, 0.3]), 42))
    track.on_sample(FakeSample("skill/poses/box", good, enc))
    assert track.refused == 0 and track.samples[0][0] == 42
    assert np.allclose(track.samples[0][1].orientation, yaw_quaternion(0.7), atol=1e-15)
    nan = ss.wire.encode(ss.wire.FramePose(a.reshape(-1), np.array([math.nan, 0, 0]), 43))
    flat = ss.wire.encode(ss.wire.FramePose(np.eye(2).reshape(-1), np.zeros(2), 44))
    for payload, encoding in [(good, "text/plain"), (good[:10], enc), (nan, enc), (flat, enc), (good + b"\0", enc)]:
        track.on_sample(FakeSample("skill/poses/box", payload, encoding))
    assert track.refused == 5 and len(track.samples) == 1
    # Bounded: beyond the cap, samples are counted as refused.
    for _ in range(4):
        track.on_sample(FakeSample("skill/poses/box", good, enc))
    assert len(track.samples) == 3 and track.refused == 7 and "not kept" in track.last_refusal


# ---- orientations ----


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])  # fmt: skip


def slerp_reference(a, b, s):
    """a (a^-1 b)^s by axis and angle: the rotation a, then s of the way along the relative one."""
    a, b = np.asarray(a), np.asarray(b)
    if a @ b < 0:
        b = -b
    r = qmul(a * [-1, -1, -1, 1], b)
    angle = 2 * math.atan2(np.linalg.norm(r[:3]), r[3])
    axis = r[:3] / np.linalg.norm(r[:3])
    step = np.array([*(axis * math.sin(s * angle / 2)), math.cos(s * angle / 2)])
    return qmul(a, step)


def test_slerp_follows_the_reference_and_takes_the_short_way():
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(200):
        a, b = rng.normal(size=4), rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        for s in [0.0, 0.1, 0.5, 0.77, 1.0]:
            got, want = np.array(rec.slerp(tuple(a), tuple(b), s)), slerp_reference(a, b, s)
            worst = max(worst, float(np.max(np.abs(got - want))))
    assert worst < 1e-12, worst
    h = math.sqrt(0.5)
    mid = rec.slerp((0, 0, 0, 1), (0, 0, h, h), 0.5)
    assert abs(mid[2] - math.sin(math.pi / 8)) < 1e-12
    assert np.allclose(rec.slerp((0, 0, 0, 1), (0, 0, -h, -h), 0.5), mid, atol=1e-12)
    # Matrices and quaternions round trip (w >= 0), on the rotations Rust's test uses.
    for q in [(0, 0, 0, 1), (h, 0, 0, h), (0, h, 0, h), (0, 0, h, h), (0, 0, 1, 0), (1, 0, 0, 0), (0.5,) * 4]:
        back = rec.quaternion_of(rec.rotation_matrix(q))
        assert np.allclose(np.abs(back), np.abs(q), atol=1e-12)
    assert np.allclose(np.array(rec.rotation_matrix(yaw_quaternion(0.4))).reshape(3, 3), rz(0.4), atol=1e-15)


# ---- one clock ----


def at_x(x: float, yaw: float) -> rec.Pose:
    return rec.Pose((x, 2 * x, 0.0), yaw_quaternion(yaw))


def line(label: str, from_ms: int, every_ms: int, n: int) -> rec.Series:
    """x moves 1 m/s, the yaw 1 rad/s: both known at any time."""
    samples = [((from_ms + i * every_ms) * MS, at_x((from_ms + i * every_ms) / 1000, (from_ms + i * every_ms) / 1000))
               for i in range(n)]  # fmt: skip
    return rec.Series(label, samples, key=f"skill/poses/{label}")


def test_sources_at_their_own_rates_meet_on_one_clock_over_their_common_span():
    slow, fast = line("hand", 100, 33, 40), line("goal", 0, 8, 200)
    c = rec.clock([slow, fast], 100.0, 100 * MS)
    assert c.start_ns == 100 * MS and c.ticks == 129  # 0.1 s to 1.387 s, as resample.rs's test
    for series in (slow, fast):
        poses = rec.resample(series, c)
        for k, p in enumerate(poses):
            t = c.at(k) / 1e9
            want = at_x(t, t)
            assert abs(p.position[0] - want.position[0]) < 1e-9 and abs(p.position[1] - want.position[1]) < 1e-9
            assert np.allclose(p.orientation, want.orientation, atol=1e-9), k


def test_duplicates_and_late_arrivals_are_sorted_out():
    s = lambda t, x: (t, at_x(x, 0.0))  # noqa: E731
    assert rec.sorted_samples([s(3, 3.0), s(1, 1.0), s(2, 2.0), s(2, 2.5)]) == [s(1, 1.0), s(2, 2.5), s(3, 3.0)]


def test_a_gap_inside_the_span_is_refused_naming_the_source_and_where():
    hand = line("hand (stream:hand)", 0, 10, 100)
    hand.samples = [x for x in hand.samples if not 510 * MS <= x[0] < 650 * MS]  # 150 ms from 0.5 s
    with pytest.raises(ss.RecordingRefused) as e:
        rec.clock([hand], 100.0, 100 * MS)
    assert "hand (stream:hand): no sample for 150 ms from 0.500 s" in str(e.value), str(e.value)
    assert "max_gap_ms=100" in str(e.value)
    rec.clock([hand], 100.0, 200 * MS)


def test_silence_no_overlap_fixed_only_and_too_short_are_refused():
    with pytest.raises(ss.NoSamples, match=r"hand: 1 samples received.*skill/poses/hand") as e:
        rec.clock([line("hand", 0, 10, 1)], 100.0, 100 * MS)
    assert isinstance(e.value, ss.NoReply)
    with pytest.raises(ss.RecordingRefused, match="do not overlap"):
        rec.clock([line("hand", 0, 10, 10), line("goal", 500, 10, 10)], 100.0, 100 * MS)
    with pytest.raises(ss.RecordingRefused, match="every source is fixed"):
        rec.clock([rec.Series("hand", fixed=at_x(0, 0))], 100.0, 100 * MS)
    with pytest.raises(ss.RecordingRefused, match="less than two ticks"):
        rec.clock([line("hand", 0, 5, 2)], 100.0, 100 * MS)


def test_a_still_frame_is_constant_and_a_moving_one_per_tick():
    c = rec.Clock(0, 1e7, 3)
    still = rec.frame_spec(rec.resample(rec.Series("f", fixed=at_x(1.0, 0.3)), c))
    assert still.A.shape == (3, 3) and still.b.tolist() == [1.0, 2.0, 0.0]
    assert np.allclose(still.A, rz(0.3), atol=1e-15)
    moving = rec.frame_spec([at_x(0.0, 0.0), at_x(1.0, 0.5)])
    assert moving.A.shape == (2, 3, 3) and moving.b.shape == (2, 3)
    d = rec.demo([at_x(0.0, 0.0), at_x(1.0, 0.0)], [[at_x(0, 0)] * 2], [at_x(3, 0)] * 2)
    assert d.x.tolist() == [[0, 0, 0], [1, 2, 0]] and len(d.frames) == 1 and d.input.tolist() == [[3, 6, 0]] * 2
    assert d.t is None and d.dx is None


# ---- smoothing ----


def test_the_local_quadratic_fit_reproduces_a_quadratic_exactly_on_uneven_times():
    rng = np.random.default_rng(7)
    t = np.cumsum(np.r_[0.01, 0.004 + 0.012 * rng.uniform(size=119)])
    f = np.stack([1 + 2 * t - 3 * t * t, -0.5 + t * t], axis=1)
    df = np.stack([2 - 6 * t, 2 * t], axis=1)
    for window in [0.001, 0.05, 0.15, 10.0]:
        x, dx, ddx = rec.local_polynomial(t, f, window)
        assert np.max(np.abs(x - f)) < 1e-12 and np.max(np.abs(dx - df)) < 1e-9
        assert np.max(np.abs(ddx - [-6.0, 2.0])) < 1e-7
    # smooth.rs's windows: shifted at the ends, widened to 4 samples.
    t = [n * 0.01 for n in range(1, 11)]
    assert rec._window_around(t, 0, 1e-6) == (0, 4) and rec._window_around(t, 9, 1e-6) == (6, 10)
    assert [rec._window_around(t, n, 0.06) for n in (0, 5, 9)] == [(0, 7), (2, 9), (3, 10)]
    with pytest.raises(ss.InvalidInput, match="too few"):
        rec.local_polynomial([0.1, 0.2, 0.3], [[0.0]] * 3, 0.15)


def test_a_recording_is_smoothed_as_the_cli_smooths_it():
    """x = t^2 / 2 sampled at 100 Hz: the fit reproduces it, dx = t and ddx = 1 at every tick."""
    p = rec.plan(ss.Keys(), "stream:hand", seconds=1.0, smooth=0.1)
    enc = ss.wire.FramePose.encoding()
    for i in range(101):
        t = i / 100
        pose = ss.wire.FramePose(np.eye(3).reshape(-1), np.array([t * t / 2, 0.0, 0.0]), 10**18 + i * 10 * MS)
        p.tracks[0].receive("skill/poses/hand", enc, ss.wire.encode(pose))
    d = rec.finish(p)
    k = np.arange(101) / 100
    # A source whose every sample is refused is said so, not only "is it publishing?".
    p = rec.plan(ss.Keys(), "ros2:/tf", seconds=1.0)
    p.tracks[0].on_sample(FakeSample(TF_KEY.replace("/hand/", "/tf/"), bytes.fromhex(GOLDEN["tf_message"]["cdr_hex"])))
    with pytest.raises(ss.NoSamples, match=r"0 samples received.*1 samples were refused, the last: .*name the child"):
        rec.finish(p)
    assert len(d.x) == 101 and np.max(np.abs(d.x[:, 0] - k * k / 2)) < 1e-12
    assert np.max(np.abs(d.dx[:, 0] - k)) < 1e-9 and np.max(np.abs(d.ddx[:, 0] - 1.0)) < 1e-7


# ---- live, on loopback ----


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


def finished(proc, what: str, timeout: float = 60):
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{what} did not finish within {timeout} s")
    assert proc.returncode == 0, f"{what} exited with {proc.returncode}"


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
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(config)
        self.publisher = self.session.declare_publisher(self.key)
        self.samples, self.matched = [], False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def serialize(self, stamp, p, q) -> bytes:
        if self.child:
            return self.messages.tf_message(stamp, "world", self.child, p, q)
        return self.messages.pose_stamped(stamp, "world", p, q)

    def run(self):
        deadline = time.monotonic() + 15
        while not self.publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        self.matched = self.publisher.matching_status.matching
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
    (table,) = demo.frames
    assert not table.moving and table.b.tolist() == [0.4, 0.0, 0.3] and np.array_equal(table.A, np.eye(3))


class StreamPublisher:
    """FramePose streams on ``<prefix>/poses/NAME`` from the test's own zenoh session (a thread,
    bounded): at 100 Hz wall time, capture times on a 10 ms grid with +-2 ms of jitter, every
    tenth pair sent in swapped order and every 25th sample twice (a replay)."""

    def __init__(self, endpoint: str, poses, seconds: float, delay: float = 0.0):
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(config)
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
    got = {}

    def recording():
        with ss.Client(trainer.endpoint) as c:
            got["demo"] = c.record(
                "stream:pyhand",
                {"table": "fixed:0.4,0,0.3,0,0,0.6,0.8", "box": "stream:pybox", "cup": "stream:pycup"},
                "stream:pybox", seconds=4, rate=50, progress=False,
            )  # fmt: skip

    thread = threading.Thread(target=recording)
    thread.start()
    pub.go.set()
    thread.join(30)
    pub.close()
    demo = got["demo"]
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


@pytest.mark.parametrize("smooth", [None, 0.1])
def test_one_live_stream_recorded_by_skill_record_and_client_record_is_the_same_demo(trainer, tmp_path, smooth):
    names = {"hand": f"bothhand{int(bool(smooth))}", "cup": f"bothcup{int(bool(smooth))}"}
    pub = StreamPublisher(trainer.endpoint, {names["hand"]: hand_path, names["cup"]: cup_path}, 2.5)
    demos, log = tmp_path / "both.demos.json", tmp_path / "record.log"
    got = {}
    frames = {"cup": f"stream:{names['cup']}", "torso": "fixed:0,0,0.4"}

    def recording():
        with ss.Client(trainer.endpoint) as c:
            got["demo"] = c.record(f"stream:{names['hand']}", frames, seconds=5, rate=100, smooth=smooth,
                                   progress=False)  # fmt: skip

    thread = threading.Thread(target=recording)
    thread.start()
    args = ["record", "--hand", f"stream:{names['hand']}", "--frame", f"cup=stream:{names['cup']}", "--frame",
            "torso=fixed:0,0,0.4", "--seconds", "5", "--rate", "100", "-o", str(demos), "--connect", trainer.endpoint]
    if smooth:
        args += ["--smooth", str(smooth)]
    with open(log, "wb") as err:
        cli = subprocess.Popen([str(BIN / "skill"), *args], stdout=subprocess.DEVNULL, stderr=err)
        try:
            wait_until(lambda: "recording" in log.read_text(), 10, "skill record did not start")
            time.sleep(0.5)
            pub.go.set()
        finally:
            finished(cli, "skill record")
            thread.join(30)
            pub.close()
    rust = json.loads(demos.read_text())["demos"][0]
    py = got["demo"]
    rx = np.array(rust["x"])
    stamps, _, hand_b = pub.series(names["hand"])
    if smooth is None:
        # Their first ticks, found on the published samples: the same, so every tick is shared.
        starts = start_on_published(rx[0], stamps, hand_b), start_on_published(py.x[0], stamps, hand_b)
        assert starts[0] == starts[1], f"the two recordings start {abs(starts[0] - starts[1]) / 1e6:.1f} ms apart"
    n = min(len(rx), len(py.x))
    assert len(rx) == len(py.x) and n >= 225, (len(rx), len(py.x))
    diff_x = float(np.max(np.linalg.norm(rx[:n] - py.x[:n], axis=1)))
    if smooth:
        # Smoothed: x, dx and ddx of the same local quadratic fit (smooth.rs in Rust, numpy here).
        diff_dx = float(np.max(np.abs(np.array(rust["dx"]) - py.dx)))
        diff_ddx = float(np.max(np.abs(np.array(rust["ddx"]) - py.ddx)))
        print(f"smoothed over {smooth} s: dx differs by {diff_dx:.3e} m/s, ddx by {diff_ddx:.3e} m/s^2")
        assert diff_dx < 1e-6 and diff_ddx < 1e-4, (diff_dx, diff_ddx)
        assert float(np.max(np.abs(py.x - np.array(rust["x"])))) < 1e-9
    rust_cup, rust_torso = rust["frames"]
    cup, torso = py.frames
    diff_b = float(np.max(np.linalg.norm(np.array(rust_cup["b"])[:n] - cup.b[:n], axis=1)))
    diff_a = float(np.max(np.abs(np.array(rust_cup["A"])[:n] - cup.A[:n])))
    print(f"online vs offline{' (smoothed)' if smooth else ''}: skill record {len(rx)} samples, Client.record {len(py.x)}; over {n} common ticks "
          f"max |x| difference {diff_x:.3e} m, moving frame b {diff_b:.3e} m, A {diff_a:.3e}")  # fmt: skip
    assert diff_x < 1e-6 and diff_b < 1e-6 and diff_a < 1e-6
    assert np.array_equal(np.array(rust_torso["A"]), torso.A) and rust_torso["b"] == torso.b.tolist()
    assert rust.get("t") is None and py.t is None
    assert (rust.get("dx") is None) == (py.dx is None) and (rust.get("ddx") is None) == (py.ddx is None)


def test_a_silent_source_is_no_samples_naming_its_key():
    with ss.Client(None) as c:
        with pytest.raises(ss.NoSamples, match=r"hand \(ros2:/nobody\): 0 samples received.*5/nobody/\*/\*"):
            c.record("ros2:/nobody", seconds=0.3, ros_domain=5, progress=False)
        with pytest.raises(ss.InvalidInput, match="seconds"):
            c.record("stream:hand", seconds=0, progress=False)
