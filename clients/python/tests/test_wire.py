"""The codec against the golden bytes the Rust tests write (proto/golden/*.bin), both ways:
the messages below are built here with the values of proto/tests/golden.rs, encoded and
compared byte for byte; the golden bytes are decoded and compared field by field."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import GOLDEN

from skillspring import wire
from skillspring.errors import ProtocolError

W = wire


def settings_kv14():
    return W.TrainingSettings(components=3, kv=14.0)


def job_status():
    return W.JobStatus("reach", 4, W.JobState.RUNNING, 3, 100, -2.5, 0.125, 0, "")


def a(*v):
    return np.array(v, dtype=float)


# The same values as proto/tests/golden.rs.
EXPECTED = {
    "DemoUpload": W.DemoUpload(
        0.5,
        ["start", "goal"],
        W.WireDemo(
            samples=2, dim=2, t=a(0.5, 1.0), x=a(1, 2, 3, 4), dx=a(), ddx=a(), input_dim=0,
            input=a(),
            frames=[
                W.WireFrame(False, a(1, 0, 0, 1), a(0, 0)),
                # A constant, b moving: the frame moves, A repeated per sample.
                W.WireFrame(True, a(0, -1, 1, 0, 0, -1, 1, 0), a(1, 1, 2, 2)),
            ],
        ),
    ),  # fmt: skip
    "DemoAdded": W.DemoAdded(7, 200),
    "DemoList": W.DemoList("reach", 0.01, ["start", "goal"], [W.DemoInfo(1, 200, 2), W.DemoInfo(2, 180, 2)]),
    "DemoDeleted": W.DemoDeleted(3),
    "TrainRequest": W.TrainRequest(settings_kv14()),
    "TrainAccepted": W.TrainAccepted(4),
    "CancelRequest": W.CancelRequest(4),
    "JobStatus": job_status(),
    "JobList": W.JobList([job_status()]),
    "ModelMessage": W.ModelMessage(
        "reach",
        2,
        W.WireModel(
            components=1, frames=1, dim=2, priors=a(1.0), mu=a(0.5, 1.5),
            sigma=a(1.0, 0.25, 0.25, 2.0), frame_names=["goal"], kp=100.0,
            kv=math.sqrt(200.0), input_kind=W.InputKind.TIME, input_dim=1,
            phase_alpha=math.log(100.0), phase_tau=2.0, input_min=a(0.01), input_max=a(2.0),
            dt=0.01, steps=200, log_likelihood=-1.25, iterations=7,
            log_likelihood_history=a(-3.0, -1.25), settings=W.TrainingSettings(components=1),
        ),
    ),  # fmt: skip
    "FramePose": W.FramePose(a(0, -1, 1, 0), a(0.5, 0.25)),
    "ReproducerControl": W.ReproducerControl(W.ControlCommand.SET_TIME_SCALE, 0.5, ""),
    "ReproducerStatus": W.ReproducerStatus("arm", "reach", 2, True, 0.75, 1.0, 750, 2),
    "ReproducerTelemetry": W.ReproducerTelemetry(
        "arm", 2, 9, 0.01, a(0.01), a(1, 2), a(1, 0, 0, 1), a(100, 0, 0, 100), a(0.5, 0.5),
        a(0.25, 0.75), 0,
    ),  # fmt: skip
    "LoopStats": W.LoopStats(1000, 1, 40.0, 80.0, 120.0, 300.0, 4.0, 6.0, 20.0),
    "ReproduceRequest": W.ReproduceRequest(
        version=0,
        frames=[
            W.WireFrame(False, a(1, 0, 0, 1), a(0, 0)),
            W.WireFrame(True, a(1, 0, 0, 1, 0, -1, 1, 0), a(1, 1, 2, 2)),
        ],
        input_dim=0, input=a(), x0=a(0.5, -0.5), dt=None, steps=2,
        stiffness=W.StiffnessKind.VARIABLE, kp_min=50.0, kp_max=None,
        covariance=W.CovarianceKind.PAPER, samples=1, seed=3, noise_correlation=0.25,
    ),  # fmt: skip
    "Reproduction": W.WireReproduction(
        skill="reach", model_version=2, steps=2, dim=1, input_dim=1, frames=2, components=1,
        sample_count=1, t=a(0.01, 0.02), input=a(0.01, 0.02), attractor=a(1.0, 1.5),
        attractor_cov=a(0.25, 0.5), x=a(0.0, 0.125), dx=a(0.5, 1.0), ddx=a(50.0, 25.0),
        relevance=a(0.75, 0.25, 0.5, 0.5), activations=a(1.0, 1.0),
        stiffness_mode=W.StiffnessKind.CONSTANT, stiffness=a(), sample_attractor=a(1.25, 1.75),
        sample_x=a(0.0, 0.25), world_mu=a(0.5, 1.0), world_sigma=a(1.0, 0.5, 0.5, 2.0),
    ),  # fmt: skip
    "ErrorReply": W.ErrorReply(W.ErrorCode.TOO_LARGE, "demo of 104857600 bytes exceeds the limit"),
}


def same(x, y, where=""):
    """Field-by-field equality (arrays exactly, types too)."""
    if dataclasses.is_dataclass(x):
        assert type(x) is type(y), where
        for f in dataclasses.fields(x):
            same(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
    elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        assert isinstance(y, np.ndarray) and isinstance(x, np.ndarray), where
        assert x.dtype == y.dtype == np.float64 and np.array_equal(x, y), f"{where}: {x} != {y}"
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), where
        for i, (p, q) in enumerate(zip(x, y)):
            same(p, q, f"{where}[{i}]")
    else:
        assert type(x) is type(y) and x == y, f"{where}: {x!r} != {y!r}"


def test_every_golden_file_is_covered():
    files = sorted(p.stem for p in GOLDEN.glob("*.bin"))
    assert files == sorted(EXPECTED), "a golden file without a Python case, or the reverse"
    assert sorted(wire.MESSAGES) == files


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_encoding_equals_the_golden_bytes(name):
    golden = (GOLDEN / f"{name}.bin").read_bytes()
    assert wire.encode(EXPECTED[name]) == golden


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_decoding_the_golden_bytes(name):
    cls = wire.MESSAGES[name]
    golden = (GOLDEN / f"{name}.bin").read_bytes()
    same(wire.decode(cls, cls.encoding(), golden), EXPECTED[name], name)


def test_a_wrong_schema_truncation_or_trailing_bytes_are_refused():
    golden = (GOLDEN / "DemoUpload.bin").read_bytes()
    with pytest.raises(ProtocolError, match="expected a skillspring/DemoUpload/1 payload"):
        wire.decode(W.DemoUpload, "application/octet-stream;skillspring/DemoAdded/1", golden)
    for cut in (1, 9, len(golden) - 1):
        with pytest.raises(ProtocolError, match="malformed"):
            wire.decode_bytes(W.DemoUpload, golden[:cut])
    with pytest.raises(ProtocolError, match="1 bytes after the message"):
        wire.decode_bytes(W.DemoUpload, golden + b"\0")
    bad_enum = bytearray((GOLDEN / "ErrorReply.bin").read_bytes())
    bad_enum[0] = 9
    with pytest.raises(ProtocolError, match="no ErrorCode variant 9"):
        wire.decode_bytes(W.ErrorReply, bytes(bad_enum))
    # A length that claims more than the payload holds is refused, not allocated.
    huge = bytearray((GOLDEN / "FramePose.bin").read_bytes())
    huge[0:8] = (1 << 60).to_bytes(8, "little")
    with pytest.raises(ProtocolError):
        wire.decode_bytes(W.FramePose, bytes(huge))
