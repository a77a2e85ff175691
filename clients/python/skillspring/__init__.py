"""skillspring: learn a robot skill from a few demonstrations and reproduce it (DS-GMR with a
task-parameterized GMM, Calinon et al., Humanoids 2012), from Python.

>>> import skillspring as ss
>>> with ss.Client() as c:                    # the trainer on tcp/127.0.0.1:7447
...     c.add_demo("reach", x, frames={"start": (A0, b0), "goal": (A1, b1)}, dt=0.01)
...     model = c.train("reach", components=4)
...     plan = c.reproduce("reach", [(A0, b0), (A1, b1)], x0=b0)

The method runs in the services (Rust); this package talks to them over zenoh
(``proto/WIRE.md``) and draws what they compute (``skillspring.plot``).
"""

from .client import Client
from .control import ReproducerControl
from .data import (
    Demo,
    Demos,
    Frame,
    Model,
    Reproduction,
    Telemetry,
    load_demos,
    rotation_from_quaternion,
    save_demos,
    save_frames,
)
from .errors import (
    BadRequest,
    Conflict,
    ConnectionFailed,
    InternalError,
    InvalidInput,
    NoReply,
    NotFound,
    ProtocolError,
    RobotNotHeld,
    ServiceError,
    SkillspringError,
    SpawnFailed,
    TooLarge,
    TrainingFailed,
    Unavailable,
)
from .job import Job
from .keys import Keys
from .record import NoSamples, PoseSource, RecordingRefused
from .spawn import Services, spawn
from .subscription import Subscription
from .wire import JobState, JobStatus, LoopStats, ReproducerState, ReproducerStatus, TrainingSettings

__version__ = "0.1.0"

__all__ = [
    "BadRequest", "Client", "Conflict", "ConnectionFailed", "Demo", "Demos", "Frame",
    "InternalError", "InvalidInput", "Job", "JobState", "JobStatus", "Keys", "LoopStats",
    "Model", "NoReply", "NoSamples", "NotFound", "PoseSource", "ProtocolError", "Reproduction", "ReproducerControl", "RobotNotHeld",
    "RecordingRefused", "ReproducerState", "ReproducerStatus", "ServiceError", "Services", "SkillspringError", "SpawnFailed", "Subscription", "Telemetry",
    "TooLarge", "TrainingFailed", "TrainingSettings", "Unavailable", "load_demos",
    "rotation_from_quaternion", "save_demos", "save_frames", "spawn",
]  # fmt: skip
