"""The wire codec of ``proto/WIRE.md``: bincode 2 with fixed-width little-endian integers.

Every message is a dataclass with a ``SCHEMA`` (``skillspring/<Name>/<version>``) and a
``FIELDS`` list of ``(name, type)`` in wire order, made from its fields' annotations. Types are
``U64``, ``F64``, ``BOOL``, ``STR``, an :class:`enum.IntEnum` subclass (a u32 variant index),
another message class (a nested struct), ``Vec(t)`` and ``Opt(t)``. A ``Vec(F64)`` is a 1-D
float64 numpy array, read with one ``numpy.frombuffer``; matrices travel flat and row-major with
their sizes beside them.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import operator
import reprlib
import secrets
import struct
import types
import typing
from typing import Any, ClassVar, Type, TypeVar

import numpy as np

from .errors import InvalidInput, ProtocolError

ENCODING = "application/octet-stream"

U64 = "u64"
F64 = "f64"
BOOL = "bool"
STR = "str"


@dataclasses.dataclass(frozen=True)
class Vec:
    item: Any


@dataclasses.dataclass(frozen=True)
class Opt:
    item: Any


F64S = Vec(F64)


class Message:
    """Base of every wire message (a dataclass with ``SCHEMA`` and ``FIELDS``)."""

    SCHEMA: ClassVar[str] = ""
    FIELDS: ClassVar[list] = []

    @classmethod
    def encoding(cls) -> str:
        """The zenoh encoding the message travels with."""
        return f"{ENCODING};{cls.SCHEMA}"


M = TypeVar("M", bound=Message)


def _is_struct(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, Message)


def _is_enum(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, enum.IntEnum)


_U64_MAX = (1 << 64) - 1
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")
_U32 = struct.Struct("<I")


def _path(parent: str, name: str) -> str:
    """A field's path in error messages: ``demo.frames[0].a``."""
    return f"{parent}.{name}" if parent else name


def _show(v: Any) -> str:
    """A refused value in a message, kept short (str() of a huge int even raises)."""
    if isinstance(v, int) and v.bit_length() > 128:
        return f"an integer of {v.bit_length()} bits"
    return reprlib.repr(v)


def _variant(t: Type[enum.IntEnum], v: Any) -> enum.IntEnum | None:
    """``v`` as a member of ``t``: itself, or its index; another enum's member is not one,
    though its number might be."""
    if isinstance(v, t):
        return v
    if isinstance(v, enum.Enum):
        return None
    try:
        return t(operator.index(v))
    except (TypeError, ValueError):
        return None


class _Writer:
    """Appends a message's bytes. A value that does not fit its wire type is refused with an
    error naming its field, before anything is sent (never a bare struct.error)."""

    def __init__(self, schema: str):
        self.out = bytearray()
        self.schema = schema

    def fail(self, path: str, detail: str) -> InvalidInput:
        return InvalidInput(f"cannot encode {self.schema}: at {path}: {detail}")

    def write(self, t: Any, v: Any, path: str) -> None:
        out = self.out
        if t == U64:
            try:
                n = operator.index(v)  # an int, not a float silently truncated
            except TypeError:
                raise self.fail(path, f"{_show(v)} is not an integer") from None
            if not 0 <= n <= _U64_MAX:
                raise self.fail(path, f"{_show(n)} does not fit in a u64 (0 to 2**64-1)")
            out += _U64.pack(n)
        elif t == F64:
            # NaN and infinities are valid f64s; a str is refused, not parsed by float().
            try:
                x = None if isinstance(v, (str, bytes)) else float(v)
            except (TypeError, ValueError, OverflowError):
                x = None
            if x is None:
                raise self.fail(path, f"{_show(v)} is not a number")
            out += _F64.pack(x)
        elif t == BOOL:
            if not isinstance(v, (bool, np.bool_)):
                raise self.fail(path, f"{_show(v)} is not a bool")
            out += b"\x01" if v else b"\x00"
        elif t == STR:
            if not isinstance(v, str):
                raise self.fail(path, f"{_show(v)} is not a string")
            try:
                b = v.encode("utf-8")
            except UnicodeEncodeError:  # a lone surrogate
                raise self.fail(path, "cannot be encoded as UTF-8") from None
            out += _U64.pack(len(b)) + b
        elif _is_enum(t):
            variant = _variant(t, v)
            if variant is None:
                raise self.fail(path, f"{_show(v)} is not a variant of {t.__name__}")
            out += _U32.pack(int(variant))
        elif _is_struct(t):
            if not isinstance(v, t):
                raise self.fail(path, f"is a {type(v).__name__}, not a {t.__name__}")
            for name, ft in t.FIELDS:
                self.write(ft, getattr(v, name), _path(path, name))
        elif isinstance(t, Opt):
            if v is None:
                out += b"\x00"
            else:
                out += b"\x01"
                self.write(t.item, v, path)
        elif isinstance(t, Vec):
            # None and a str are "sequences" to numpy and list(); neither is meant here.
            if v is None or isinstance(v, (str, bytes)):
                raise self.fail(path, f"{_show(v)} is not a sequence")
            if t.item == F64:
                try:
                    a = np.ascontiguousarray(np.asarray(v, dtype="<f8").reshape(-1))
                except (TypeError, ValueError, OverflowError):
                    raise self.fail(path, "is not a sequence of numbers") from None
                out += _U64.pack(a.size) + a.tobytes()
            else:
                try:
                    items = list(v)
                except TypeError:
                    raise self.fail(path, f"a {type(v).__name__} is not a sequence") from None
                out += _U64.pack(len(items))
                for i, x in enumerate(items):
                    self.write(t.item, x, f"{path}[{i}]")
        else:  # pragma: no cover - a bug in a FIELDS table
            raise TypeError(f"unknown wire type {t!r}")


def encode(message: Message) -> bytes:
    """The bytes of a message; InvalidInput (a ValueError) names a field that does not fit."""
    w = _Writer(message.SCHEMA or type(message).__name__)
    w.write(type(message), message, "")
    return bytes(w.out)


@functools.lru_cache(maxsize=None)
def _min_size(t: Any) -> int:
    """The fewest bytes a value of wire type ``t`` takes: a claimed count of n items needs at
    least n times this many, which is checked before anything is allocated."""
    if t in (U64, F64, STR) or isinstance(t, Vec):  # STR and Vec: their u64 length
        return 8
    if t == BOOL or isinstance(t, Opt):  # Opt: its tag
        return 1
    if _is_enum(t):
        return 4
    if _is_struct(t):
        return sum(_min_size(ft) for _, ft in t.FIELDS)
    raise TypeError(f"unknown wire type {t!r}")  # pragma: no cover


class _Reader:
    """A cursor over untrusted bytes. Every read checks what remains before it allocates, and
    every refusal is a ProtocolError naming the field's path, in the Rust codec's words
    (``proto/src/wire.rs``): ``malformed <schema> payload: at <path>: <detail>``."""

    def __init__(self, data: bytes, schema: str):
        self.data = memoryview(data).cast("B")
        self.at = 0
        self.schema = schema

    def fail(self, path: str, detail: str) -> ProtocolError:
        return ProtocolError(f"malformed {self.schema} payload: at {path}: {detail}")

    def remaining(self) -> int:
        return len(self.data) - self.at

    def take(self, n: int, path: str) -> memoryview:
        r = self.remaining()
        if n > r:
            raise self.fail(path, f"needs {n} bytes but only {r} remain")
        b = self.data[self.at : self.at + n]
        self.at += n
        return b

    def count(self, path: str, item_size: int) -> int:
        """A u64 length prefix of items of at least ``item_size`` bytes, bounded by the rest."""
        n = _U64.unpack(self.take(8, path))[0]
        r = self.remaining()
        if n * item_size > r:
            raise self.fail(path, f"claims a length of {n} but only {r} bytes remain")
        return n

    def read(self, t: Any, path: str) -> Any:
        if t == U64:
            return _U64.unpack(self.take(8, path))[0]
        if t == F64:
            return _F64.unpack(self.take(8, path))[0]
        if t == BOOL:
            b = self.take(1, path)[0]
            if b > 1:
                raise self.fail(path, f"{b} is not a bool (0 or 1)")
            return b == 1
        if t == STR:
            raw = self.take(self.count(path, 1), path)
            try:
                return str(raw, "utf-8")
            except UnicodeDecodeError:
                raise self.fail(path, "is not valid UTF-8") from None
        if _is_enum(t):
            i = _U32.unpack(self.take(4, path))[0]
            try:
                return t(i)
            except ValueError:
                raise self.fail(path, f"{i} is not a variant of {t.__name__}") from None
        if _is_struct(t):
            return t(**{name: self.read(ft, _path(path, name)) for name, ft in t.FIELDS})
        if isinstance(t, Opt):
            tag = self.take(1, path)[0]
            if tag > 1:
                raise self.fail(path, f"{tag} is not an option tag (0 or 1)")
            return self.read(t.item, path) if tag == 1 else None
        if isinstance(t, Vec):
            n = self.count(path, _min_size(t.item))
            if t.item == F64:
                raw = self.take(8 * n, path)
                return np.frombuffer(raw, dtype="<f8", count=n).astype(np.float64)
            return [self.read(t.item, f"{path}[{i}]") for i in range(n)]
        raise TypeError(f"unknown wire type {t!r}")  # pragma: no cover


def decode_bytes(cls: Type[M], data: bytes) -> M:
    """Decodes the bytes of a message whose schema is known; trailing bytes are an error.
    Any bytes either decode or raise ProtocolError, without allocating more than they hold."""
    r = _Reader(data, cls.SCHEMA)
    m = r.read(cls, "")
    if r.remaining():
        raise ProtocolError(f"malformed {cls.SCHEMA} payload: {r.remaining()} bytes after the message")
    return m


def decode(cls: Type[M], encoding: str, data: bytes) -> M:
    """Decodes a payload after checking the encoding it came with."""
    if encoding != cls.encoding():
        raise ProtocolError(
            f"expected a {cls.SCHEMA} payload (encoding `{cls.encoding()}`), got encoding "
            f"`{encoding}`"
        )
    return decode_bytes(cls, data)


# The wire types of the annotations that are not a wire type themselves (as enums and messages are).
_WIRE_TYPES = {int: U64, float: F64, bool: BOOL, str: STR, np.ndarray: F64S}


def _wire_type(annotation: Any) -> Any:
    """The wire type of a field's annotation: ``int`` a u64, ``float`` an f64, ``np.ndarray`` a
    ``Vec(F64)``, ``list[t]`` a ``Vec(t)``, ``t | None`` an ``Opt(t)``."""
    if _is_enum(annotation) or _is_struct(annotation):
        return annotation
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is list:
        return Vec(_wire_type(args[0]))
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 2 and type(None) in args:
        return Opt(_wire_type(next(a for a in args if a is not type(None))))
    if annotation in _WIRE_TYPES:
        return _WIRE_TYPES[annotation]
    raise TypeError(f"no wire type for the annotation {annotation!r}")  # pragma: no cover - a bug in a message


def _message(schema: str):
    """Class decorator, over ``@dataclasses.dataclass``: a message with its wire schema, and its
    ``FIELDS`` from the dataclass's fields, so that each field is declared once, in wire order."""

    def wrap(cls):
        annotations = typing.get_type_hints(cls)
        cls.SCHEMA = schema
        cls.FIELDS = [(f.name, _wire_type(annotations[f.name])) for f in dataclasses.fields(cls)]
        return cls

    return wrap


# ---- enums (variant order is the wire index: members are numbered by their place) ----


class InputKind(enum.IntEnum):
    TIME, PHASE, TASK = range(3)


class InitKind(enum.IntEnum):
    TIME, KMEANS = range(2)


class JobState(enum.IntEnum):
    QUEUED, RUNNING, DONE, FAILED, CANCELLED = range(5)

    @property
    def is_final(self) -> bool:
        return self in (JobState.DONE, JobState.FAILED, JobState.CANCELLED)


class ErrorCode(enum.IntEnum):
    BAD_REQUEST, NOT_FOUND, CONFLICT, TOO_LARGE, UNAVAILABLE, INTERNAL = range(6)


class ControlCommand(enum.IntEnum):
    START, STOP, RESET, SET_TIME_SCALE, SELECT_SKILL, STATUS = range(6)


class StiffnessKind(enum.IntEnum):
    CONSTANT, VARIABLE = range(2)


class CovarianceKind(enum.IntEnum):
    MOMENT_MATCHED, PAPER = range(2)


class ReproducerState(enum.IntEnum):
    """Where a reproducer is (``proto/src/lifecycle.rs``; ``status().state`` and telemetry
    ``sample.state``). The member names are the Rust names, which WIRE.md and the services'
    logs use. Every state but ``Running`` and ``Done`` holds the robot (the command is
    ``COMMAND_HOLD``: the joint side decelerates to rest)."""

    def __new__(cls, value: int, doc: str):
        member = int.__new__(cls, value)
        member._value_ = value
        member.__doc__ = doc
        return member

    Idle = 0, "No model (none yet, or a SelectSkill dropped the old skill's): hold."
    Ready = 1, "A model, not started (no Start yet, no ``--autostart``): hold."
    WaitingForFrames = 2, (
        "Started, but a streamed frame has had no fresh pose since the motion's start: the "
        "clock does not advance, hold."
    )
    Running = 3, "The skill's clock advances and the command drives the robot (eq. 1)."
    HoldingStale = 4, (
        "A streamed frame went stale while running (``--on-stale hold``): the clock stops, "
        "hold; back to ``Running`` from the same skill time when fresh poses return."
    )
    Stopped = 5, (
        "An operator's Stop or Reset: hold; only a Start leaves it (a new model, autostart or "
        "a SelectSkill do not)."
    )
    Done = 6, (
        "The motion's end reached (the input at the end of its training range): the clock "
        "stops and the command keeps the final attractor, driving the robot."
    )

    @property
    def drives(self) -> bool:
        """The command drives the robot (``Running``, ``Done``); otherwise it holds."""
        return self in (ReproducerState.Running, ReproducerState.Done)

    @property
    def advances_clock(self) -> bool:
        """The skill's clock advances (only while ``Running``)."""
        return self is ReproducerState.Running

    def __str__(self) -> str:
        return self.name


# ---- messages (field order is the wire order; see WIRE.md) ----


@_message("")
@dataclasses.dataclass
class KpRange(Message):
    """The range ``[kp_min, kp_max]`` the eigenvalues of variable stiffness K^P are mapped onto."""

    kp_min: float
    kp_max: float


@_message("")
@dataclasses.dataclass
class TrainingSettings(Message):
    """Training settings with the pbdlib-compatible defaults of FORMATS.md."""

    components: int
    kp: float = 100.0
    kv: float | None = None
    input: InputKind = InputKind.TIME
    init: InitKind = InitKind.TIME
    reg: float = 1e-8
    init_reg: float = 1e-4
    tol: float = 1e-5
    min_iter: int = 5
    max_iter: int = 100
    seed: int = 0
    phase_alpha: float = float(np.log(100.0))
    # Smoothing window (s) for derived derivatives; None: pbdlib's forward differences.
    smooth: float | None = None
    # Learn the attractor for variable stiffness in this range (version 3); None: constant kp, kv.
    variable_stiffness: KpRange | None = None


@_message("")
@dataclasses.dataclass
class WireFrame(Message):
    moving: bool
    a: np.ndarray
    b: np.ndarray


@_message("")
@dataclasses.dataclass
class WireDemo(Message):
    samples: int
    dim: int
    t: np.ndarray
    x: np.ndarray
    dx: np.ndarray
    ddx: np.ndarray
    input_dim: int
    input: np.ndarray
    frames: list[WireFrame]


@_message("skillspring/DemoUpload/2")
@dataclasses.dataclass
class DemoUpload(Message):
    """A demonstration with its skill's ``dt`` and frame names: the request of a demo add and
    the reply to a demo get. ``request_id`` (0: none; 0 in a get's reply) makes an add
    idempotent: the trainer answers a repeated id of the same skill with the first
    ``DemoAdded`` instead of storing the demo twice, so a client can retry after a timeout."""

    dt: float
    frame_names: list[str]
    demo: WireDemo
    request_id: int = 0


def new_request_id() -> int:
    """A fresh ``DemoUpload.request_id``: uniform over 1..2**64-1 (0 means none)."""
    return 1 + secrets.randbelow(_U64_MAX)


@_message("skillspring/DemoAdded/1")
@dataclasses.dataclass
class DemoAdded(Message):
    id: int
    samples: int


@_message("")
@dataclasses.dataclass
class DemoInfo(Message):
    id: int
    samples: int
    dim: int


@_message("skillspring/DemoList/1")
@dataclasses.dataclass
class DemoList(Message):
    skill: str
    dt: float
    frame_names: list[str]
    demos: list[DemoInfo]


@_message("skillspring/DemoDeleted/1")
@dataclasses.dataclass
class DemoDeleted(Message):
    id: int


@_message("skillspring/TrainRequest/3")
@dataclasses.dataclass
class TrainRequest(Message):
    settings: TrainingSettings


@_message("skillspring/TrainAccepted/1")
@dataclasses.dataclass
class TrainAccepted(Message):
    job: int


@_message("skillspring/CancelRequest/1")
@dataclasses.dataclass
class CancelRequest(Message):
    job: int


@_message("skillspring/JobStatus/2")
@dataclasses.dataclass
class JobStatus(Message):
    """A training job's state (the progress publications and the jobs query). ``converged``
    (when done): EM stopped on its tolerance, not at ``max_iter``; ``warnings``: what to know
    about the model (few demos per component, derivative noise, EM at ``max_iter``)."""

    skill: str
    job: int
    state: JobState
    iteration: int
    max_iter: int
    log_likelihood: float
    elapsed_s: float
    model_version: int
    message: str
    converged: bool
    warnings: list[str]


@_message("skillspring/JobList/2")
@dataclasses.dataclass
class JobList(Message):
    jobs: list[JobStatus]


@_message("")
@dataclasses.dataclass
class WireModel(Message):
    components: int
    frames: int
    dim: int
    priors: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    frame_names: list[str]
    kp: float
    kv: float
    input_kind: InputKind
    input_dim: int
    phase_alpha: float
    phase_tau: float
    input_min: np.ndarray
    input_max: np.ndarray
    dt: float
    steps: int
    log_likelihood: float
    iterations: int
    log_likelihood_history: np.ndarray
    settings: TrainingSettings


@_message("skillspring/ModelMessage/3")
@dataclasses.dataclass
class ModelMessage(Message):
    skill: str
    version: int
    model: WireModel


@_message("skillspring/ErrorReply/1")
@dataclasses.dataclass
class ErrorReply(Message):
    code: ErrorCode
    message: str


@_message("skillspring/FramePose/2")
@dataclasses.dataclass
class FramePose(Message):
    """A pose of one candidate frame: ``world = A local + b``, ``a`` D*D row-major, ``b`` D,
    measured at ``captured_ns``: UNIX time in ns on the publisher's clock
    (:func:`time.time_ns`). A reproducer judges the pose's age on it (a buffered or replayed
    pose is not fresh), within a tolerance for the offset between the hosts' clocks."""

    a: np.ndarray
    b: np.ndarray
    captured_ns: int


@_message("skillspring/ReproducerControl/2")
@dataclasses.dataclass
class ReproducerControl(Message):
    """A control request to a robot's reproducers: ``effector`` names the one it is for
    (``None``: every one); ``requester`` is the sender's zenoh session id, for the
    reproducer's log (declared by the sender: it proves nothing)."""

    command: ControlCommand
    time_scale: float = 1.0
    skill: str = ""
    effector: int | None = None
    requester: str = ""


@_message("")
@dataclasses.dataclass
class StaleFrame(Message):
    """A frame whose latest pose is older than the reproducer's configured age: its ``name``
    and ``age_s``, seconds since its latest good pose (``None``: it has had none)."""

    name: str
    age_s: float | None


@_message("skillspring/ReproducerStatus/3")
@dataclasses.dataclass
class ReproducerStatus(Message):
    """Where a reproducer is: its skill and model, its lifecycle ``state``
    (:class:`ReproducerState`: whether the command drives or holds, and why), the clock ``t``.
    ``model_version`` is 0 while it has no model; ``running``: a Start (or autostart) is in
    force, the skill runs once its frames are fresh; ``stale_frames``: bit j set, frame j is
    older than the configured age, and ``stale`` names them with their ages
    (:class:`StaleFrame`); ``effector``: the one this reproducer drives. Counted since the
    reproducer started: ``refused_models``
    (not matching its binding, or breaking a limit; the running model ran on),
    ``refused_poses`` (non-finite, singular A, no or a future capture time, a non-unit
    effector orientation; the frame kept its last good pose) and ``tick_errors`` (ticks that
    failed and were answered with a hold)."""

    robot: str
    skill: str
    state: ReproducerState
    model_version: int
    running: bool
    t: float
    time_scale: float
    ticks: int
    stale_frames: int
    stale: list[StaleFrame]
    effector: int
    refused_models: int
    refused_poses: int
    tick_errors: int


@_message("skillspring/ReproducerTelemetry/4")
@dataclasses.dataclass
class ReproducerTelemetry(Message):
    """Downsampled state of a reproducer's loop. ``state`` (:class:`ReproducerState`) is the
    lifecycle state at this tick: telemetry flows in every state (D = 0 without a model).
    ``relevance_axes`` is r_jd, P*D row-major (version 3); ``skill`` and ``effector`` tell a
    robot's arms apart, each a reproducer publishing on the same key (version 4)."""

    robot: str
    skill: str
    effector: int
    state: ReproducerState
    model_version: int
    state_seq: int
    t: float
    input: np.ndarray
    attractor: np.ndarray
    attractor_cov: np.ndarray
    stiffness: np.ndarray
    x: np.ndarray
    relevance: np.ndarray
    relevance_axes: np.ndarray
    stale_frames: int


@_message("skillspring/LoopStats/2")
@dataclasses.dataclass
class LoopStats(Message):
    """1 kHz loop statistics of a reproducer (published every second); ``effector`` tells a
    robot's arms apart, each a reproducer publishing on the same key (version 2)."""

    ticks: int
    late_ticks: int
    latency_p50_us: float
    latency_p99_us: float
    latency_p999_us: float
    latency_max_us: float
    tick_p50_us: float
    tick_p99_us: float
    tick_max_us: float
    effector: int


@_message("skillspring/ReproduceRequest/1")
@dataclasses.dataclass
class ReproduceRequest(Message):
    version: int
    frames: list[WireFrame]
    input_dim: int
    input: np.ndarray
    x0: np.ndarray
    dt: float | None
    steps: int | None
    stiffness: StiffnessKind
    kp_min: float | None
    kp_max: float | None
    covariance: CovarianceKind
    samples: int
    seed: int
    noise_correlation: float | None


@_message("skillspring/Reproduction/2")
@dataclasses.dataclass
class WireReproduction(Message):
    """A reproduce reply, flat (WIRE.md); version 2 added ``relevance_axes`` (N*P*D)."""

    skill: str
    model_version: int
    steps: int
    dim: int
    input_dim: int
    frames: int
    components: int
    sample_count: int
    t: np.ndarray
    input: np.ndarray
    attractor: np.ndarray
    attractor_cov: np.ndarray
    x: np.ndarray
    dx: np.ndarray
    ddx: np.ndarray
    relevance: np.ndarray
    relevance_axes: np.ndarray
    activations: np.ndarray
    stiffness_mode: StiffnessKind
    stiffness: np.ndarray
    sample_attractor: np.ndarray
    sample_x: np.ndarray
    world_mu: np.ndarray
    world_sigma: np.ndarray


#: Every message with a schema, by the name of its golden file.
MESSAGES = {
    cls.SCHEMA.split("/")[1]: cls
    for cls in [
        DemoUpload, DemoAdded, DemoList, DemoDeleted, TrainRequest, TrainAccepted,
        CancelRequest, JobStatus, JobList, ModelMessage, ErrorReply, FramePose,
        ReproducerControl, ReproducerStatus, ReproducerTelemetry, LoopStats, ReproduceRequest,
        WireReproduction,
    ]
}  # fmt: skip
