"""One demonstration from live pose sources, as ``skill record`` makes it
(``clients/cli/src/record``): :meth:`skillspring.Client.record` is the thin front of this module.

The sources have the syntax of ``proto/src/sources.rs`` (WIRE.md, "Pose sources"):

- ``stream:NAME``: a ``FramePose`` stream on ``<prefix>/poses/NAME`` (a mocap bridge);
- ``ros2:/TOPIC[#CHILD]``: rmw_zenoh's ``<domain>/TOPIC/*/*`` (any type, any hash), a
  ``PoseStamped``, a ``TransformStamped`` or the ``TFMessage`` transform of child frame CHILD;
- ``robot:ROBOT/N``: a ``FramePose`` on ``<prefix>/joint/ROBOT/effector/N`` (kinesthetic teaching);
- ``fixed:X,Y,Z[,QX,QY,QZ,QW]``: no key, the pose given.

Every sample is kept with its capture time (a ``FramePose``'s ``captured_ns``, a ROS 2 header
stamp); a sample over 64 KiB, one that does not decode or holds no valid pose is counted as
refused and dropped, on zenoh's thread, never raising there. At the end the sources are put on
one clock (``clients/cli/src/record/resample.rs``): each sorted by capture time with one sample
per capture time, the span they all cover ticked at ``rate``, positions read linearly and
orientations by slerp between the two samples around each tick, and a gap longer than
``max_gap_ms`` refused rather than bridged. The ROS 2 messages are read here from the CDR spec
(``proto/src/ros2.rs``), bounded by the payload: every claimed length is checked against the
bytes that remain before anything is taken.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import re
import struct
import sys
import threading
import time
from typing import Mapping, Sequence

import numpy as np

from . import wire
from .data import Demo, Frame
from .errors import InvalidInput, NoReply, ProtocolError, SkillspringError
from .keys import Keys, is_name, name_rule

# The bounds of `skill record` (clients/cli/src/record/mod.rs) and proto/src/ros2.rs.
MAX_SECONDS = 600.0
MAX_SAMPLES = 600_000
MAX_PAYLOAD = 64 * 1024
MAX_TOPIC_LEN = 255
MAX_EFFECTORS = 2
QUATERNION_TOLERANCE = 0.01
IDENTITY = (0.0, 0.0, 0.0, 1.0)

_SYNTAX = "a source is stream:NAME, ros2:/TOPIC[#CHILD], robot:ROBOT/N or fixed:X,Y,Z[,QX,QY,QZ,QW]"
_TOKEN = re.compile(r"[A-Za-z0-9_]+")
_INDEX = re.compile(r"\+?[0-9]+")
# What Rust's f64 parser takes: decimal numbers with an optional exponent, inf, infinity, nan.
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?(?:inf|infinity|nan)", re.IGNORECASE)
_HASH = re.compile(r"RIHS01_[0-9a-f]{64}|TypeHashNotSupported")
_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

# The DDS-mangled type names rmw_zenoh puts in its keys (`<pkg>::msg::dds_::<Name>_`).
ROS2_TYPES = {
    "geometry_msgs::msg::dds_::PoseStamped_": "geometry_msgs/msg/PoseStamped",
    "geometry_msgs::msg::dds_::TransformStamped_": "geometry_msgs/msg/TransformStamped",
    "tf2_msgs::msg::dds_::TFMessage_": "tf2_msgs/msg/TFMessage",
}


class NoSamples(NoReply):
    """A sampled source sent fewer than two poses during the recording: is it publishing, on
    the key named? (a :class:`~skillspring.NoReply`, so a ``TimeoutError``)."""

    def __init__(self, label: str, key: str, got: int, seconds: float | None = None, refused: str = ""):
        SkillspringError.__init__(
            self, f"{label}: {got} samples received, at least 2 are needed: is it publishing (on {key})?{refused}"
        )
        self.key, self.timeout, self.label, self.got = key, seconds, label, got


class RecordingRefused(SkillspringError, ValueError):
    """The samples cannot make a demo on one clock: the sources do not overlap in time, overlap
    for less than two ticks, or one has a gap longer than ``max_gap_ms`` (the message names the
    source and where)."""


# ---- poses ----


@dataclasses.dataclass(frozen=True)
class Pose:
    """A position and an orientation (unit quaternion ``(x, y, z, w)``, ROS order)."""

    position: tuple
    orientation: tuple = IDENTITY


def unit_quaternion(q) -> tuple:
    """``q`` normalised, or ValueError if more than 1 % from unit norm; zero reads as the identity."""
    q = tuple(float(v) for v in q)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if norm == 0.0:
        return IDENTITY
    if not math.isfinite(norm) or abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"the quaternion {list(q)} has norm {norm:.4f}, not 1 within {QUATERNION_TOLERANCE}")
    return tuple(v / norm for v in q)


def rotation_matrix(q) -> tuple:
    """The rotation matrix (row-major, 9 numbers) of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w),
        2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w),
        2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


def quaternion_of(m) -> tuple:
    """The unit quaternion ``(x, y, z, w)``, ``w >= 0``, of a rotation matrix (row-major), by
    Shepperd's method (the largest of the four candidates is divided by)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4.0)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (s / 4.0, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, s / 4.0, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, s / 4.0, (m10 - m01) / s)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[3] < 0.0 else 1.0
    return tuple(sign * v / norm for v in q)


def slerp(a, b, s: float) -> tuple:
    """Spherical linear interpolation between unit quaternions, ``s`` in [0, 1], along the
    shorter arc (``q`` and ``-q`` are one rotation)."""
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0.0:
        dot, b = -dot, tuple(-v for v in b)
    if dot > 1.0 - 1e-9:
        # Nearly equal: the chord is the arc (and sin(theta) would vanish).
        wa, wb = 1.0 - s, s
    else:
        theta = math.acos(dot)
        sin = math.sin(theta)
        wa, wb = math.sin((1.0 - s) * theta) / sin, math.sin(s * theta) / sin
    q = tuple(wa * a[i] + wb * b[i] for i in range(4))
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return tuple(v / norm for v in q)


# ---- sources ----


def topic_chunks(topic: str) -> str:
    """The ROS 2 topic's name as key chunks (no leading slash), or ValueError saying why it is
    not one: ``/`` then tokens of ``[A-Za-z0-9_]``, none empty, none starting with a digit."""

    def bad(why: str) -> ValueError:
        return ValueError(f"`{topic}` is not a ROS 2 topic name: {why}")

    if len(topic.encode("utf-8", "surrogatepass")) > MAX_TOPIC_LEN:
        raise bad("longer than 255 bytes")
    if not topic.startswith("/"):
        raise bad("it must start with `/`")
    chunks = topic[1:]
    for token in chunks.split("/"):
        if not token:
            raise bad("it has an empty part (`//`, or a `/` at the end)")
        if not _TOKEN.fullmatch(token):
            raise bad("its parts are letters, digits and `_`")
        if token[0].isdigit():
            raise bad("a part may not start with a digit")
    return chunks


def ros2_key(domain: int, topic: str) -> str:
    """The subscriber key of ``topic`` on ``domain`` whatever its type and hash
    (``ros2::topic_key_any_type``): ``<domain>/<topic without its leading slash>/*/*``."""
    return f"{int(domain)}/{topic_chunks(topic)}/*/*"


def parse_ros2_key(key: str) -> tuple[int, str, str] | None:
    """A concrete rmw_zenoh data key taken apart (``ros2::parse_key``): the domain, the topic
    (with its leading slash) and the DDS-mangled type name; None for anything else."""
    chunks = key.split("/")
    if len(chunks) < 4:
        return None
    domain, hash_, type_name = chunks[0], chunks[-1], chunks[-2]
    if not domain or not domain.isascii() or not domain.isdigit() or int(domain) >= 1 << 32:
        return None
    if not _HASH.fullmatch(hash_) or not _is_dds_message_name(type_name):
        return None
    topic = "/" + "/".join(chunks[1:-2])
    try:
        topic_chunks(topic)
    except ValueError:
        return None
    return int(domain), topic, type_name


def _is_dds_message_name(name: str) -> bool:
    package, sep, rest = name.partition("::msg::dds_::")
    if not sep or not rest.endswith("_"):
        return False
    return bool(_IDENT.fullmatch(package)) and bool(_IDENT.fullmatch(rest[:-1]))


@dataclasses.dataclass(frozen=True)
class PoseSource:
    """Where poses come from: ``kind`` is ``stream`` (``name``), ``ros2`` (``name`` the topic,
    ``child`` a ``TFMessage``'s child frame), ``robot`` (``name`` the robot, ``effector``) or
    ``fixed`` (``pose``). :meth:`parse` reads the text form; ``str()`` writes it."""

    kind: str
    name: str = ""
    child: str | None = None
    effector: int = 0
    pose: Pose | None = None

    @classmethod
    def parse(cls, text) -> "PoseSource":
        """A source from its text (a PoseSource is returned as it is); InvalidInput, with the
        syntax, for anything else."""
        if isinstance(text, PoseSource):
            return text
        if not isinstance(text, str):
            raise InvalidInput(f"`{text!r}`: not a source; {_SYNTAX}")

        def bad(why: str) -> InvalidInput:
            return InvalidInput(f"`{text}`: {why}; {_SYNTAX}")

        kind, sep, rest = text.partition(":")
        if not sep:
            raise bad("no `kind:`")
        if kind == "stream":
            if not is_name(rest):
                raise bad(name_rule("stream", rest))
            return cls("stream", rest)
        if kind == "ros2":
            topic, sep, child = rest.partition("#")
            if sep and not child:
                raise bad("`#` is followed by the child frame's name")
            try:
                topic_chunks(topic)
            except ValueError as e:
                raise bad(str(e)) from None
            return cls("ros2", topic, child if sep else None)
        if kind == "robot":
            robot, sep, n = rest.rpartition("/")
            if not sep:
                raise bad("robot:ROBOT/N names the robot and the effector")
            if not is_name(robot):
                raise bad(name_rule("robot", robot))
            if not _INDEX.fullmatch(n):
                raise bad("N is an effector's index")
            effector = int(n)
            if effector >= MAX_EFFECTORS:
                raise bad(f"a robot has effectors 0..{MAX_EFFECTORS}")
            return cls("robot", robot, effector=effector)
        if kind == "fixed":
            try:
                return cls("fixed", pose=_parse_fixed(rest))
            except ValueError as e:
                raise bad(str(e)) from None
        raise bad(f"unknown kind `{kind}`")

    def __str__(self) -> str:
        if self.kind == "ros2":
            return f"ros2:{self.name}" + (f"#{self.child}" if self.child else "")
        if self.kind == "robot":
            return f"robot:{self.name}/{self.effector}"
        if self.kind == "fixed":
            return "fixed:" + ",".join(repr(v) for v in (*self.pose.position, *self.pose.orientation))
        return f"stream:{self.name}"

    def key(self, keys: Keys, ros_domain: int = 0) -> str | None:
        """The key expression its samples arrive on (None for a fixed pose)."""
        if self.kind == "stream":
            return keys.pose(self.name)
        if self.kind == "ros2":
            return ros2_key(ros_domain, self.name)
        if self.kind == "robot":
            return keys.effector_pose(self.name, self.effector)
        return None

    def decode(self, key: str, encoding: str, payload: bytes) -> tuple[int, Pose] | None:
        """One sample that arrived on ``key``: its capture time (UNIX ns) and pose, or None when
        it holds no pose of this source (a ``TFMessage`` without the child frame). Raises
        ProtocolError for anything that is not a valid pose; the size is the caller's to bound."""
        if self.kind in ("stream", "robot"):
            frame = wire.decode(wire.FramePose, encoding, payload)
            a = [float(v) for v in frame.a]
            b = [float(v) for v in frame.b]
            if not all(math.isfinite(v) for v in a + b):
                raise ProtocolError("a pose holds a non-finite number")
            if len(b) != 3 or len(a) != 9:
                raise ProtocolError(f"a pose from `{self}` needs three dimensions (A 3x3, b 3); got b of {len(b)}")
            return frame.captured_ns, Pose(tuple(b), quaternion_of(a))
        if self.kind == "ros2":
            parsed = parse_ros2_key(key)
            if parsed is None or parsed[2] not in ROS2_TYPES:
                raise ProtocolError(
                    f"the key `{key}` is not a ROS 2 data key of a known type (PoseStamped, TransformStamped, TFMessage)"
                )
            stamped = decode_ros2_pose(ROS2_TYPES[parsed[2]], payload, self.child)
            if stamped is None:
                return None
            stamp_ns, position, orientation, _ = stamped
            # As the Rust recorder reads it: a FramePose of the pose, then its pose again.
            return stamp_ns, Pose(position, quaternion_of(rotation_matrix(orientation)))
        return time.time_ns(), self.pose


def _parse_fixed(text: str) -> Pose:
    """``X[,Y[,Z]]`` (the rest 0, no rotation) or ``X,Y,Z,QX,QY,QZ,QW``."""
    parts = [p.strip() for p in text.split(",")]
    if not all(_FLOAT.fullmatch(p) for p in parts):
        raise ValueError("fixed: takes numbers separated by commas")
    v = [float(p) for p in parts]
    if not all(math.isfinite(x) for x in v):
        raise ValueError("fixed: takes finite numbers")
    if 1 <= len(v) <= 3:
        return Pose(tuple(v + [0.0] * (3 - len(v))), IDENTITY)
    if len(v) == 7:
        return Pose(tuple(v[:3]), unit_quaternion(v[3:]))
    raise ValueError("fixed: takes X[,Y[,Z]] or X,Y,Z,QX,QY,QZ,QW")


# ---- ROS 2 messages in CDR ----


class _Cdr:
    """A cursor over a CDR body (after the encapsulation header): every primitive aligned to its
    size from the body's start, every read checked against what remains."""

    def __init__(self, body: bytes, little: bool, ty: str):
        self.body, self.at, self.ty = body, 0, ty
        self.order = "<" if little else ">"

    def fail(self, detail: str) -> ProtocolError:
        return ProtocolError(f"the {self.ty} payload is not valid CDR: {detail}")

    def take(self, n: int, what: str) -> bytes:
        left = len(self.body) - self.at
        if n > left:
            raise self.fail(f"{what} needs {n} bytes at offset {self.at} but only {left} remain")
        b = self.body[self.at : self.at + n]
        self.at += n
        return b

    def align(self, n: int, what: str) -> None:
        if self.at % n:
            self.take(n - self.at % n, f"the padding before {what}")

    def prim(self, fmt: str, what: str):
        size = struct.calcsize(fmt)
        self.align(size, what)
        return struct.unpack(self.order + fmt, self.take(size, what))[0]

    def count(self, what: str, item_size: int) -> int:
        """A u32 length of items of at least ``item_size`` bytes, bounded by the rest."""
        n = self.prim("I", what)
        if n * item_size > len(self.body) - self.at:
            raise self.fail(f"{what} claims {n} but only {len(self.body) - self.at} bytes remain")
        return n

    def string(self, what: str) -> str:
        raw = self.take(self.count(f"{what}'s length", 1), what)
        # The length counts the NUL terminator; an empty string may come without one.
        try:
            return raw[:-1].decode("utf-8") if raw else ""
        except UnicodeDecodeError:
            raise self.fail(f"{what} is not valid UTF-8") from None

    def header(self) -> tuple[int, int, str]:
        return self.prim("i", "stamp.sec"), self.prim("I", "stamp.nanosec"), self.string("frame_id")

    def doubles(self, n: int, what: str) -> tuple:
        return tuple(self.prim("d", what) for _ in range(n))


# The fewest bytes a TransformStamped takes: stamp 8, two string lengths 8, seven doubles 56.
_TRANSFORM_MIN = 72


def decode_ros2_pose(ros_type: str, payload: bytes, child: str | None = None):
    """The pose in a ROS 2 sample of ``ros_type`` (``geometry_msgs/msg/PoseStamped``,
    ``geometry_msgs/msg/TransformStamped`` or ``tf2_msgs/msg/TFMessage``), as
    ``ros2::decode_pose``: ``(stamp_ns, position, orientation, frame_id)``, or None for a
    ``TFMessage`` without ``child``'s transform (or a ``TransformStamped`` of another child).

    Refuses (ProtocolError) more than 64 KiB, an encapsulation other than plain CDR (0x0000 big
    endian, 0x0001 little endian), a claimed length beyond the bytes left, more than 3 bytes
    after the message, non-finite numbers, a stamp before 1970 or with 10^9 ns or more, and a
    quaternion more than 1 % from unit norm (returned normalised; zero reads as the identity)."""
    name = ros_type.rsplit("/", 1)[-1]
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"a payload of {len(payload)} bytes is larger than the {MAX_PAYLOAD} bytes accepted")
    if ros_type == "tf2_msgs/msg/TFMessage" and child is None:
        raise ProtocolError(
            "a TFMessage holds the transforms of many frames: name the child frame (`ros2:/TOPIC#CHILD`)"
        )
    if len(payload) < 4:
        raise ProtocolError(f"a payload of {len(payload)} bytes is shorter than its 4-byte CDR encapsulation header")
    representation = int.from_bytes(payload[:2], "big")
    if representation not in (0, 1):
        raise ProtocolError(
            f"encapsulation 0x{representation:04x} is not plain CDR (0x0000 big endian, 0x0001 little endian); "
            "XCDR2 and parameter lists are not read"
        )
    r = _Cdr(payload[4:], representation == 1, ros_type)
    if ros_type == "geometry_msgs/msg/PoseStamped":
        header = r.header()
        values = r.doubles(7, "pose")
    elif ros_type == "geometry_msgs/msg/TransformStamped":
        header = r.header()
        child_id = r.string("child_frame_id")
        values = r.doubles(7, "transform")
        if child is not None and child != child_id:
            _trailing(r, name)
            return None
    elif ros_type == "tf2_msgs/msg/TFMessage":
        found = None
        for i in range(r.count("transforms' count", _TRANSFORM_MIN)):
            h = r.header()
            child_id = r.string(f"transforms[{i}].child_frame_id")
            v = r.doubles(7, f"transforms[{i}].transform")
            if found is None and child_id == child:
                found = (h, v)
        _trailing(r, name)
        if found is None:
            return None
        header, values = found
    else:
        raise ProtocolError(f"`{ros_type}` is not a pose type (PoseStamped, TransformStamped, TFMessage)")
    _trailing(r, name)
    position, q = values[:3], values[3:]
    if not all(math.isfinite(v) for v in position):
        raise ProtocolError("position holds a non-finite number")
    if not all(math.isfinite(v) for v in q):
        raise ProtocolError("orientation holds a non-finite number")
    try:
        orientation = unit_quaternion(q)
    except ValueError as e:
        raise ProtocolError(str(e)) from None
    sec, nanosec, frame_id = header
    if sec < 0:
        raise ProtocolError(f"the header stamp has {sec} s, before 1970")
    if nanosec >= 1_000_000_000:
        raise ProtocolError(f"the header stamp has {nanosec} ns, not below 10^9")
    return sec * 1_000_000_000 + nanosec, position, orientation, frame_id


def _trailing(r: _Cdr, name: str) -> None:
    extra = len(r.body) - r.at
    if extra > 3:
        raise ProtocolError(f"the {name} payload has {extra} bytes after its message (at most 3 of padding are allowed)")


# ---- one clock (resample.rs) ----


@dataclasses.dataclass
class Series:
    """What one role of the recording (the hand, a frame, the input) reads: ``samples``
    (``(captured_ns, Pose)`` pairs) of a source, or ``fixed``, one pose for every tick."""

    label: str
    samples: list | None = None
    fixed: Pose | None = None
    key: str = ""


@dataclasses.dataclass(frozen=True)
class Clock:
    """The common clock: the first tick (UNIX ns), the period (ns) and the number of ticks."""

    start_ns: int
    period_ns: float
    ticks: int

    def at(self, k: int) -> int:
        x = k * self.period_ns
        n = math.floor(x)
        # Rust's f64::round: half away from zero (x - floor(x) is exact).
        return self.start_ns + (n + 1 if x - n >= 0.5 else n)


def sorted_samples(samples) -> list:
    """Sorted by capture time, one sample per capture time (the last to arrive): a pose
    delivered twice (two routes, a replay) is one measurement."""
    out: list = []
    for s in sorted(samples, key=lambda s: s[0]):
        if out and out[-1][0] == s[0]:
            out[-1] = s
        else:
            out.append(s)
    return out


def clock(series: Sequence[Series], rate: float, max_gap_ns: int) -> Clock:
    """The ticks of ``rate`` Hz within the span every sampled series covers (sorted first),
    after checking that none has a gap longer than ``max_gap_ns`` inside it. NoSamples for a
    series of fewer than 2 samples, RecordingRefused for no overlap, a span shorter than two
    ticks, or a gap."""
    start, end, spans = 0, None, []
    for s in series:
        if s.samples is None:
            continue
        if len(s.samples) < 2:
            raise NoSamples(s.label, s.key, len(s.samples))
        first, last = s.samples[0][0], s.samples[-1][0]
        spans.append(f"{s.label}: {first / 1e9 % 1000.0:.3f}-{last / 1e9 % 1000.0:.3f} s")
        start = max(start, first)
        end = last if end is None else min(end, last)
    if end is None:
        raise RecordingRefused(
            "the sources do not overlap in time (every source is fixed: give the hand a source that moves)"
        )
    if end <= start:
        raise RecordingRefused(
            f"the sources do not overlap in time ({', '.join(spans)}): were they all publishing at once, on one clock?"
        )
    period_ns = 1e9 / rate
    ticks = math.floor(float(end - start) / period_ns) + 1
    if ticks < 2:
        raise RecordingRefused(
            f"the sources overlap for {(end - start) / 1e9:.3f} s, less than two ticks of rate {rate:g} Hz"
        )
    for s in series:
        if s.samples is not None:
            _check_gaps(s.label, s.samples, start, end, max_gap_ns)
    return Clock(start, period_ns, ticks)


def _check_gaps(label: str, samples: list, start: int, end: int, max_gap_ns: int) -> None:
    for (a, _), (b, _) in zip(samples, samples[1:]):
        if b > start and a < end and b - a > max_gap_ns:
            raise RecordingRefused(
                f"{label}: no sample for {(b - a) / 1e6:.0f} ms from {max(a - start, 0) / 1e9:.3f} s into the "
                f"recording, longer than max_gap_ms={max_gap_ns / 1e6:g}: no demo is made (record again, or "
                "raise the bound if the source is that slow)"
            )


def resample(series: Series, c: Clock) -> list:
    """The series' pose at every tick of ``c``: between the two samples around a tick, the
    position linearly and the orientation by slerp."""
    if series.samples is None:
        return [series.fixed] * c.ticks
    samples = series.samples
    out = []
    i = 0
    for k in range(c.ticks):
        t = c.at(k)
        # Ticks increase: the bracketing pair only moves forward.
        while i + 2 < len(samples) and samples[i + 1][0] <= t:
            i += 1
        (ta, a), (tb, b) = samples[i], samples[i + 1]
        s = 0.0 if tb == ta else min(max((float(t) - float(ta)) / float(tb - ta), 0.0), 1.0)
        p = tuple(a.position[r] + s * (b.position[r] - a.position[r]) for r in range(3))
        out.append(Pose(p, slerp(a.orientation, b.orientation, s)))
    return out


def frame_spec(poses: list) -> Frame:
    """A candidate frame from its poses, one per tick: constant (A (3, 3), b (3,)) when every
    pose is the first, else one per tick (A (N, 3, 3), b (N, 3))."""
    if all(p == poses[0] for p in poses):
        return Frame(np.array(rotation_matrix(poses[0].orientation)).reshape(3, 3), np.array(poses[0].position))
    return Frame(np.array([rotation_matrix(p.orientation) for p in poses]).reshape(-1, 3, 3),
                 np.array([p.position for p in poses]))  # fmt: skip


def demo(hand: list, frames: Sequence[list], input: list | None = None) -> Demo:
    """One demonstration: the hand's positions ``x``, the frames' poses and the input's
    positions at every tick; ``t`` is left out (the ticks are uniform: ``dt = 1 / rate``)."""
    return Demo(
        x=np.array([p.position for p in hand]),
        frames=[frame_spec(poses) for poses in frames],
        input=None if input is None else np.array([p.position for p in input]),
    )


# ---- smoothing (services/model/src/smooth.rs) ----

SMOOTH_ORDER = 2
MIN_WINDOW_SAMPLES = SMOOTH_ORDER + 2


def _window_around(t: Sequence[float], n: int, window: float) -> tuple[int, int]:
    """The samples ``lo:hi`` of the window centred on sample ``n``, shifted (not shrunk) at the
    ends, widened to the nearest MIN_WINDOW_SAMPLES samples when it holds fewer."""
    length, first, last = len(t), t[0], t[-1]
    eps = 1e-9 * (last - first)
    lo_t, hi_t = t[n] - window / 2.0 - eps, t[n] + window / 2.0 + eps
    if lo_t < first:
        hi_t += first - lo_t
        lo_t = first
    if hi_t > last:
        lo_t -= hi_t - last
        hi_t = last
    lo = min(bisect.bisect_left(t, lo_t), n)
    hi = max(bisect.bisect_right(t, hi_t), n + 1)
    while hi - lo < MIN_WINDOW_SAMPLES:
        left = t[n] - t[lo - 1] if lo > 0 else None
        right = t[hi] - t[n] if hi < length else None
        if left is not None and (right is None or left <= right):
            lo -= 1
        else:
            hi += 1
    return lo, hi


def local_polynomial(t, v, window: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The local quadratic fit of ``smooth.rs``: ``v`` (N, D) at increasing times ``t`` (N,),
    fitted over ``window`` seconds around each sample by QR of the scaled Vandermonde matrix;
    returns the smoothed values and their first and second derivatives, each (N, D)."""
    if not (window > 0 and math.isfinite(window)):
        raise InvalidInput(f"the smoothing window must be a positive finite number of seconds, got {window}")
    t = [float(x) for x in t]
    v = np.asarray(v, dtype=np.float64)
    if len(v) < MIN_WINDOW_SAMPLES:
        raise InvalidInput(
            f"{len(v)} samples are too few to smooth: a local fit of order {SMOOTH_ORDER} needs at least "
            f"{MIN_WINDOW_SAMPLES}"
        )
    x, dx, ddx = np.empty_like(v), np.empty_like(v), np.empty_like(v)
    tt = np.array(t)
    for n in range(len(v)):
        lo, hi = _window_around(t, n, window)
        tau = tt[lo:hi] - tt[n]
        scale = float(np.max(np.abs(tau)))
        if scale <= 0.0:
            raise InvalidInput(f"the local fit at sample {n} is singular: its time stamps must differ")
        vander = (tau / scale)[:, None] ** np.arange(SMOOTH_ORDER + 1)
        q, r = np.linalg.qr(vander)
        if np.any(np.diag(r) == 0.0):
            raise InvalidInput(f"the local fit at sample {n} is singular: its time stamps must differ")
        coef = np.linalg.solve(r, q.T @ v[lo:hi])
        x[n], dx[n], ddx[n] = coef[0], coef[1] / scale, coef[2] * (2.0 / (scale * scale))
    return x, dx, ddx


def smooth_demo(d: Demo, dt: float, window: float) -> None:
    """The hand's positions smoothed and its ``dx``, ``ddx`` from the same fit (as the CLI's
    ``--smooth``: time stamps ``n * dt``, n from 1)."""
    t = [n * dt for n in range(1, len(d.x) + 1)]
    try:
        d.x, d.dx, d.ddx = local_polynomial(t, d.x, window)
    except InvalidInput as e:
        raise InvalidInput(f"smooth {window}: {e}") from None


# ---- recording ----


class Track:
    """One role of the recording: its source, its key and what arrived, appended under a lock
    from zenoh's thread and bounded (``cap`` samples; the rest counted as refused)."""

    def __init__(self, label: str, source: PoseSource, key: str | None, max_gap_ns: int, cap: int):
        self.label, self.source, self.key = label, source, key
        self.max_gap_ns, self.cap = max_gap_ns, cap
        self.lock = threading.Lock()
        self.samples: list = []
        self.refused = 0
        self.last_refusal: str | None = None
        self.overflowed = 0
        self.gaps = 0
        self.newest_ns: int | None = None
        self.window = 0
        self.closed = False

    def on_sample(self, sample) -> None:
        """The zenoh callback: never raises (a bad sample is counted and dropped)."""
        try:
            payload = sample.payload.to_bytes()
            self.receive(str(sample.key_expr), str(sample.encoding), payload)
        except Exception as e:  # on zenoh's thread, where nobody can catch
            self.refuse(f"{type(e).__name__}: {e}")

    def receive(self, key: str, encoding: str, payload: bytes) -> None:
        """One sample: over 64 KiB, or not a pose of the source, it is counted as refused."""
        if len(payload) > MAX_PAYLOAD:
            return self.refuse(f"{len(payload)} bytes, over the limit of {MAX_PAYLOAD}")
        try:
            got = self.source.decode(key, encoding, payload)
        except (SkillspringError, ValueError) as e:
            return self.refuse(str(e))
        if got is None:
            return
        captured_ns, pose = got
        with self.lock:
            if self.closed:
                return
            if len(self.samples) >= self.cap:
                self.overflowed += 1
                self.refused += 1
                self.last_refusal = f"more than {self.cap} samples: the rest was not kept"
                return
            self.samples.append((captured_ns, pose))
            self.window += 1
            if self.newest_ns is not None and captured_ns > self.newest_ns + self.max_gap_ns:
                self.gaps += 1
            self.newest_ns = captured_ns if self.newest_ns is None else max(self.newest_ns, captured_ns)

    def refuse(self, why: str) -> None:
        with self.lock:
            self.refused += 1
            self.last_refusal = why

    def live_line(self, now_ns: int) -> str:
        with self.lock:
            rate, self.window = self.window, 0
            newest, gaps, refused = self.newest_ns, self.gaps, self.refused
        if newest is None:
            age = "no pose yet"
        elif now_ns >= newest:
            age = f"{(now_ns - newest) / 1e6:.0f} ms"
        else:
            age = "ahead of this clock"
        return f"  {self.label:<16} {rate:>6} Hz  age {age:<10} gaps {gaps}  refused {refused}  ({self.source})"

    def series(self) -> Series:
        if self.source.kind == "fixed":
            return Series(self.label, fixed=self.source.pose, key="")
        with self.lock:
            samples = list(self.samples)
        return Series(f"{self.label} ({self.source})", sorted_samples(samples), key=self.key or "")


@dataclasses.dataclass
class Plan:
    """The checked arguments: the tracks (hand, frames in order, input) and the frame names."""

    tracks: list
    frame_names: list
    seconds: float
    rate: float
    max_gap_ns: int
    smooth: float | None


def _number(name: str, value) -> float:
    if isinstance(value, bool):
        raise InvalidInput(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be a number, got {value!r}") from None


def plan(
    keys: Keys,
    hand,
    frames=None,
    input=None,
    *,
    seconds: float,
    rate: float = 100.0,
    max_gap_ms: float = 100.0,
    smooth: float | None = None,
    ros_domain: int = 0,
) -> Plan:
    """Checks the arguments as ``skill record`` does its flags (InvalidInput) and makes the
    tracks. ``frames``: a mapping ``{name: source}`` or ``NAME=SOURCE`` strings, in order."""
    rate, max_gap_ms, seconds = _number("rate", rate), _number("max_gap_ms", max_gap_ms), _number("seconds", seconds)
    if not (math.isfinite(rate) and 1.0 <= rate <= 1000.0):
        raise InvalidInput(f"rate must be 1 to 1000 Hz, got {rate:g}")
    if not (math.isfinite(max_gap_ms) and max_gap_ms > 0.0):
        raise InvalidInput(f"max_gap_ms must be positive, got {max_gap_ms:g}")
    if not (math.isfinite(seconds) and 0.0 < seconds <= MAX_SECONDS):
        raise InvalidInput(f"seconds must be in (0, {MAX_SECONDS:g}], got {seconds:g}")
    if smooth is not None:
        smooth = _number("smooth", smooth)
        if not (math.isfinite(smooth) and smooth > 0.0):
            raise InvalidInput(f"smooth must be a positive number of seconds, got {smooth:g}")
    if isinstance(ros_domain, bool) or not isinstance(ros_domain, (int, np.integer)) or not 0 <= ros_domain < 1 << 32:
        raise InvalidInput(f"ros_domain must be an integer from 0 to 2**32-1, got {ros_domain!r}")
    roles = [("hand", PoseSource.parse(hand))]
    if frames is None:
        pairs = []
    elif isinstance(frames, Mapping):
        pairs = list(frames.items())
    elif isinstance(frames, str):
        raise InvalidInput("frames is a dict {name: source} or a list of NAME=SOURCE strings, not one string")
    else:
        pairs = []
        for f in frames:
            name, sep, source = str(f).partition("=")
            if not sep:
                raise InvalidInput(f"frame {f}: expected NAME=SOURCE")
            pairs.append((name, source))
    names: list = []
    for name, source in pairs:
        if not isinstance(name, str) or not is_name(name):
            raise InvalidInput(f"frame {name}: {name_rule('frame', str(name))}")
        if name in names:
            raise InvalidInput(f"frame {name} is given twice")
        try:
            parsed = PoseSource.parse(source)
        except InvalidInput as e:
            raise InvalidInput(f"frame {name}: {e}") from None
        names.append(name)
        roles.append((f"frame {name}", parsed))
    if input is not None:
        roles.append(("input", PoseSource.parse(input)))
    max_gap_ns = int(max_gap_ms * 1e6)
    cap = min(MAX_SAMPLES, int(seconds * 2000) + 1000)
    tracks = [Track(label, s, s.key(keys, int(ros_domain)), max_gap_ns, cap) for label, s in roles]
    return Plan(tracks, names, seconds, rate, max_gap_ns, smooth)


def finish(p: Plan, progress: bool = False) -> Demo:
    """The recording on one clock, as a demo (smoothed if asked)."""
    series = []
    for t in p.tracks:
        if progress and t.last_refusal is not None:
            print(f"{t.label}: {t.refused} samples refused, the last: {t.last_refusal}", file=sys.stderr)
        s = t.series()
        if s.samples is not None and len(s.samples) < 2 and t.refused:
            # Said with the silence: a source that sends what it cannot read (a TFMessage
            # without #CHILD, another type) is not silent.
            why = f" {t.refused} samples were refused, the last: {t.last_refusal}"
            raise NoSamples(s.label, s.key, len(s.samples), p.seconds, why)
        series.append(s)
    c = clock(series, p.rate, p.max_gap_ns)
    poses = [resample(s, c) for s in series]
    frames = poses[1 : 1 + len(p.frame_names)]
    input = poses[1 + len(p.frame_names)] if len(poses) > 1 + len(p.frame_names) else None
    d = demo(poses[0], frames, input)
    if p.smooth is not None:
        smooth_demo(d, 1.0 / p.rate, p.smooth)
    if progress:
        print(f"one demo of {c.ticks} samples ({c.ticks / p.rate:.2f} s at {p.rate:g} Hz)", file=sys.stderr)
    return d


def record(session, keys: Keys, hand, frames=None, input=None, *, seconds: float, rate: float = 100.0,
           max_gap_ms: float = 100.0, smooth: float | None = None, ros_domain: int = 0,
           progress: bool = True) -> Demo:  # fmt: skip
    """Subscribes to every sampled source on ``session``, keeps what arrives for ``seconds``
    (Ctrl-C ends it early and keeps the demo, as ``skill record``), undeclares, and returns the
    demo on one clock (:meth:`skillspring.Client.record` says more)."""
    p = plan(keys, hand, frames, input, seconds=seconds, rate=rate, max_gap_ms=max_gap_ms, smooth=smooth,
             ros_domain=ros_domain)  # fmt: skip
    subscribers = []
    try:
        for t in p.tracks:
            if t.key is not None:
                try:
                    subscribers.append(session.declare_subscriber(t.key, t.on_sample))
                except Exception as e:  # zenoh's own ZError
                    raise InvalidInput(f"cannot subscribe to {t.key}: {e}") from None
        if progress:
            print(f"recording {len(subscribers)} source(s) for {p.seconds:g} s at {p.rate:g} Hz", file=sys.stderr)
        started = time.monotonic()
        why = "done"
        try:
            while (left := started + p.seconds - time.monotonic()) > 0:
                time.sleep(min(1.0, left))
                if progress and time.monotonic() < started + p.seconds:
                    now = time.time_ns()
                    for t in p.tracks:
                        if t.key is not None:
                            print(t.live_line(now), file=sys.stderr)
        except KeyboardInterrupt:
            why = "interrupted (the demo is kept)"
    finally:
        for s in subscribers:
            s.undeclare()
        for t in p.tracks:
            with t.lock:
                t.closed = True
    if progress:
        print(f"recording {why} after {time.monotonic() - started:.1f} s", file=sys.stderr)
    try:
        return finish(p, progress)
    except NoSamples as e:
        e.timeout = p.seconds
        raise
