"""The messages of ``proto/WIRE.md``, as dataclasses in wire order, and their enums; the codec
(bincode 2, fixed-width little-endian integers) is ``codec.py``, whose ``encode``, ``decode``,
``decode_bytes`` and ``ENCODING`` are here too.

Every message has a ``SCHEMA`` (``skillspring/<Name>/<version>``) and a ``FIELDS`` list of
``(name, type)`` in wire order, made from its fields' annotations (``codec.py`` says which
types travel how).
"""

from __future__ import annotations

import dataclasses
import enum
import secrets

import numpy as np

# The codec's public names, re-exported: callers use `wire.encode(...)`, `wire.decode(...)`.
from .codec import _U64_MAX, ENCODING, Message, _message, decode, decode_bytes, encode  # noqa: F401

# ---- enums (variant order is the wire index: members are numbered by their place) ----


class InputKind(enum.IntEnum):
    TIME, PHASE, TASK = range(3)


class InitKind(enum.IntEnum):
    TIME, KMEANS, KBINS = range(3)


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


def _none() -> dataclasses.Field:
    """An array field that is empty unless given: the orientation's, empty without one."""
    return dataclasses.field(default_factory=lambda: np.zeros(0))


@_message("")
@dataclasses.dataclass
class KpRange(Message):
    """The range ``[kp_min, kp_max]`` the eigenvalues of variable stiffness K^P are mapped onto."""

    kp_min: float
    kp_max: float


@_message("")
@dataclasses.dataclass
class TrainingSettings(Message):
    """Training settings with the pbdlib-compatible defaults of docs/formats.md."""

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
    # The hand's orientation, N*4 (x, y, z, w per sample); empty: none (DemoUpload/3).
    q: np.ndarray = _none()


@_message("skillspring/DemoUpload/3")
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
    # With orientation K*P quaternions (x, y, z, w), and sigma over W = V + 3 (ModelMessage/4).
    mu_q: np.ndarray = _none()


@_message("skillspring/ModelMessage/4")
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


@_message("skillspring/ReproducerTelemetry/5")
@dataclasses.dataclass
class ReproducerTelemetry(Message):
    """Downsampled state of a reproducer's loop. ``state`` (:class:`ReproducerState`) is the
    lifecycle state at this tick: telemetry flows in every state (D = 0 without a model).
    ``relevance_axes`` is r_jd, P*D row-major (version 3); ``skill`` and ``effector`` tell a
    robot's arms apart, each a reproducer publishing on the same key (version 4); ``q`` and
    ``q_attractor``, the effector's orientation and the orientation attractor (4 each, x, y, z,
    w), and ``orientation_residual``, the last Gauss–Newton step of the tick's product and GMR
    (2), are empty without orientation (version 5)."""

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
    q: np.ndarray = _none()
    q_attractor: np.ndarray = _none()
    orientation_residual: np.ndarray = _none()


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


@_message("skillspring/ReproduceRequest/2")
@dataclasses.dataclass
class ReproduceRequest(Message):
    """A plan asked of the trainer (WIRE.md); version 2 added ``q0`` (4, ``x, y, z, w``: the
    hand's start orientation for a skill with orientation; empty for the identity)."""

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
    q0: np.ndarray = _none()


@_message("skillspring/Reproduction/4")
@dataclasses.dataclass
class WireReproduction(Message):
    """A reproduce reply, flat (WIRE.md); version 2 added ``relevance_axes`` (N*P*D), version 3
    the orientation: ``q_attractor`` (N*4), ``q_cov`` (N*3*3), ``q`` (N*4), ``omega`` (N*3),
    version 4 its relevance ``q_relevance`` (N*P), each empty without."""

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
    q_attractor: np.ndarray = _none()
    q_cov: np.ndarray = _none()
    q: np.ndarray = _none()
    omega: np.ndarray = _none()
    q_relevance: np.ndarray = _none()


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
