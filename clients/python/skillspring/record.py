"""One demonstration from live pose sources, recorded by the Rust recorder
(``services/ingest``): :meth:`skillspring.Client.record` runs ``skill record --json`` with the
client's endpoints, prefix and zenoh configuration and reads the one JSON object it prints
(the repository's ``docs/recording.md``, "The JSON of --json"); the failures it names become
this package's exceptions. Here too: the sources' syntax (:class:`PoseSource`, as
``services/ingest/src/sources.rs`` reads it) and a quaternion from a rotation matrix.

``skill`` is ``$SKILL_BIN``, else the ``skill`` beside the services
(:func:`skillspring.spawn.find_bin_dir`'s places): not any ``skill`` on ``PATH``, which on
Debian is procps' own.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Mapping

import numpy as np

from .data import Demo, Frame
from .errors import ConnectionFailed, InvalidInput, NoReply, SkillspringError, SpawnFailed
from .keys import Keys, is_name, name_rule

# The bounds of the recorder (services/ingest/src/record/mod.rs, sources.rs, ros2).
MAX_SECONDS = 600.0
MAX_TOPIC_LEN = 255
MAX_EFFECTORS = 2
QUATERNION_TOLERANCE = 0.01
IDENTITY = (0.0, 0.0, 0.0, 1.0)
# How long `skill record` may take past its seconds (its start, the resampling) before it is
# stopped, and how long it has to print its JSON after a Ctrl-C.
GRACE = 60.0

_SYNTAX = "a source is stream:NAME, ros2:/TOPIC[#CHILD], robot:ROBOT/N or fixed:X,Y,Z[,QX,QY,QZ,QW]"
_TOKEN = re.compile(r"[A-Za-z0-9_]+")
_INDEX = re.compile(r"\+?[0-9]+")
# What Rust's f64 parser takes: decimal numbers with an optional exponent, inf, infinity, nan.
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?(?:inf|infinity|nan)", re.IGNORECASE)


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


# ---- sources ----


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


# ---- recording, by `skill record --json` ----


def skill_binary() -> Path:
    """The ``skill`` to run (see the module's doc), or SpawnFailed naming where to put it."""
    if os.environ.get("SKILL_BIN"):
        return Path(os.environ["SKILL_BIN"])
    from .spawn import find_bin_dir  # spawn imports the client, which imports this module

    try:
        path = find_bin_dir() / "skill"
    except SpawnFailed as e:
        raise SpawnFailed(f"skill (the recorder) not found: set SKILL_BIN, or {e}") from None
    if not path.is_file():
        raise SpawnFailed(f"{path} not found: build with `cargo build --release -p skillspring-cli`, or set SKILL_BIN")
    return path


def _source(what: str, source) -> str:
    if isinstance(source, PoseSource):
        return str(source)
    if not isinstance(source, str):
        raise InvalidInput(f"{what}: `{source!r}` is not a source; {_SYNTAX}")
    return source


def _frames(frames) -> list:
    """``--frame=NAME=SOURCE`` flags of a mapping ``{name: source}`` or ``NAME=SOURCE`` strings."""
    if frames is None:
        return []
    if isinstance(frames, str):
        raise InvalidInput("frames is a dict {name: source} or a list of NAME=SOURCE strings, not one string")
    if isinstance(frames, Mapping):
        return [f"--frame={name}={_source(f'frame {name}', source)}" for name, source in frames.items()]
    return [f"--frame={f}" for f in frames]


def _argv(client, hand, frames, input, config: Path | None, **flags) -> list:
    """``skill record --json`` with the client's link and the recording's flags (``--flag=value``,
    so that a negative number is read as a value; None leaves a flag out). The recorder checks
    every value (InvalidInput from its refusal)."""
    argv = [str(skill_binary()), "record", "--json", f"--hand={_source('hand', hand)}", *_frames(frames)]
    if input is not None:
        argv.append(f"--input={_source('input', input)}")
    argv += [f"--{name.replace('_', '-')}={value}" for name, value in flags.items() if value is not None]
    argv += [f"--connect={e}" for e in client.endpoints] + [f"--prefix={client.keys.prefix}"]
    if config is not None:
        argv.append(f"--zenoh-config={config}")
    return argv


def _run(argv: list, seconds, progress: bool) -> tuple[int | None, bytes, list, bool]:
    """Runs the recorder: its exit code, its stdout, its stderr's last lines (relayed to this
    process's stderr with ``progress``) and whether it was interrupted. Ctrl-C
    (KeyboardInterrupt) ends the recording as it ends ``skill record``, the demo kept; it is
    stopped if it outlives ``seconds`` by GRACE."""
    try:
        limit = min(max(float(seconds), 0.0), MAX_SECONDS) + GRACE
    except (TypeError, ValueError):  # the recorder refuses it at once
        limit = GRACE
    interrupted = False
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out: list = []
    tail: collections.deque = collections.deque(maxlen=20)

    def relay():
        for line in proc.stderr:
            text = line.decode("utf-8", "replace")
            tail.append(text.rstrip("\n"))
            if progress:
                sys.stderr.write(text)

    # Both pipes drained at once: a long recording's JSON is larger than a pipe holds.
    threads = [threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True),
               threading.Thread(target=relay, daemon=True)]  # fmt: skip
    for t in threads:
        t.start()
    try:
        try:
            proc.wait(limit)
        except KeyboardInterrupt:
            interrupted = True
            proc.send_signal(signal.SIGINT)
            proc.wait(GRACE)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for t in threads:
        t.join(GRACE)
    return proc.returncode, b"".join(out), list(tail), interrupted


def _failure(error: dict, report: dict, seconds) -> SkillspringError:
    """The exception of the recorder's ``error`` object (its ``kind``)."""
    kind, message = error.get("kind"), str(error.get("error"))
    if kind == "no_samples":
        # Said with the silence: a source that sends what it cannot read is not silent.
        refused = ""
        for t in report.get("tracks", []):
            if f"{t['label']} ({t['source']})" == error.get("label") and t.get("refused"):
                refused = f" {t['refused']} samples were refused, the last: {t['last_refusal']}"
        return NoSamples(error.get("label"), error.get("key"), error.get("got"), float(seconds), refused)
    if kind == "refused":
        return RecordingRefused(message)
    if kind == "usage":
        return InvalidInput(message)
    if kind == "connection":
        return ConnectionFailed(message)
    return SkillspringError(f"skill record: {message}")


def record(client, hand, frames=None, input=None, *, seconds: float, rate: float = 100.0,
           max_gap_ms: float = 100.0, smooth: float | None = None, ros_domain: int = 0,
           orientation: bool = False, progress: bool = True) -> Demo:  # fmt: skip
    """Records one demo with ``skill record --json`` on the client's link
    (:meth:`skillspring.Client.record` says more)."""
    with tempfile.TemporaryDirectory(prefix="skillspring-record-") as work:
        config = client.zenoh_config
        if config is None and not client.endpoints:
            # Connected nowhere, as the client: not `skill`'s default endpoint.
            config = Path(work) / "nowhere.json5"
            config.write_text("{ scouting: { multicast: { enabled: false } } }")
        argv = _argv(client, hand, frames, input, config, seconds=seconds, rate=rate, max_gap_ms=max_gap_ms,
                     smooth=smooth, ros_domain=ros_domain)  # fmt: skip
        if orientation:
            argv.append("--orientation")
        code, out, tail, interrupted = _run(argv, seconds, progress)
    try:
        report = json.loads(out)
    except ValueError:
        if interrupted:  # ended by the signal before it could catch it
            raise KeyboardInterrupt from None
        said = [n for n, line in enumerate(tail) if line.startswith("error: ")]
        if code == 2 and said:  # its flags refused by the parser: no JSON then, and a message of lines
            words = [line.strip() for line in tail[said[-1] :] if not line.startswith(("Usage:", "For more"))]
            raise InvalidInput("skill record: " + " ".join(w for w in words if w).removeprefix("error: ")) from None
        raise SkillspringError(f"skill record ended ({code}) without its JSON: {' | '.join(tail[-5:])}") from None
    if report.get("error"):
        raise _failure(report["error"], report, seconds)
    return _demo(report["demo"])


def _demo(d: dict) -> Demo:
    """The recorder's demo as it is (a demos file's object; a recording may have no frame,
    which :meth:`Demo.from_json` refuses for training)."""

    def rows(name):
        return None if d.get(name) is None else np.array(d[name], dtype=np.float64)

    frames = [Frame(np.array(f["A"], dtype=np.float64), np.array(f["b"], dtype=np.float64)) for f in d["frames"]]
    return Demo(x=rows("x"), frames=frames, dx=rows("dx"), ddx=rows("ddx"), t=rows("t"), input=rows("input"),
                q=rows("q"))  # fmt: skip
