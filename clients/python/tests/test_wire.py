"""The codec against the golden bytes the Rust tests write (proto/golden/*.bin), both ways:
the messages below are built here with the values of proto/tests/golden.rs, encoded and
compared byte for byte; the golden bytes are decoded and compared field by field. Then hostile
bytes: truncated and mutated goldens either decode or raise ProtocolError, in the Rust
codec's words, without allocating what a length prefix claims."""

from __future__ import annotations

import dataclasses
import math
import random
import re
import struct
import tracemalloc

import numpy as np
import pytest
from conftest import GOLDEN

from skillspring import wire
from skillspring.errors import InvalidInput, ProtocolError

W = wire


def settings_kv14():
    return W.TrainingSettings(components=3, kv=14.0, smooth=0.125, variable_stiffness=W.KpRange(50.0, 200.0))


def job_status():
    return W.JobStatus("reach", 4, W.JobState.RUNNING, 3, 100, -2.5, 0.125, 0, "", False, ["w"])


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
            q=a(0, 0, 0, 1, 0, 0, -0.6, -0.8),
        ),
        request_id=0x0102_0304_0506_0708,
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
            # With orientation: sigma over V + 3 = 5 coordinates, diagonal.
            sigma=np.diag([1.0, 1.75, 2.5, 3.25, 4.0]).reshape(-1), frame_names=["goal"], kp=100.0,
            kv=math.sqrt(200.0), input_kind=W.InputKind.TIME, input_dim=1,
            phase_alpha=math.log(100.0), phase_tau=2.0, input_min=a(0.01), input_max=a(2.0),
            dt=0.01, steps=200, log_likelihood=-1.25, iterations=7,
            log_likelihood_history=a(-3.0, -1.25), settings=W.TrainingSettings(components=1),
            mu_q=a(0, 0.6, 0, 0.8),
        ),
    ),  # fmt: skip
    "FramePose": W.FramePose(a(0, -1, 1, 0), a(0.5, 0.25), 1_796_000_000_123_456_789),
    "ReproducerControl": W.ReproducerControl(W.ControlCommand.SET_TIME_SCALE, 0.5, "", 1, "a1b2c3d4e5f60718"),
    "ReproducerStatus": W.ReproducerStatus(
        "arm", "reach", W.ReproducerState.HoldingStale, 2, True, 0.75, 1.0, 750, 2,
        stale=[W.StaleFrame("goal", 0.25)], effector=1,
        refused_models=1, refused_poses=3, tick_errors=0,
    ),  # fmt: skip
    "ReproducerTelemetry": W.ReproducerTelemetry(
        "arm", "reach", 1, W.ReproducerState.Running, 2, 9, 0.01, a(0.01), a(1, 2), a(1, 0, 0, 1), a(100, 0, 0, 100), a(0.5, 0.5),
        a(0.25, 0.75), a(0.125, 0.5, 0.875, 0.5), 0, q=a(0, 0, 0, 1), q_attractor=a(0, 0.6, 0, 0.8),
        orientation_residual=a(0.5, 0.25),
    ),  # fmt: skip
    "LoopStats": W.LoopStats(1000, 1, 40.0, 80.0, 120.0, 300.0, 4.0, 6.0, 20.0, 1),
    "ReproduceRequest": W.ReproduceRequest(
        version=0,
        frames=[
            W.WireFrame(False, a(1, 0, 0, 1), a(0, 0)),
            W.WireFrame(True, a(1, 0, 0, 1, 0, -1, 1, 0), a(1, 1, 2, 2)),
        ],
        input_dim=0, input=a(), x0=a(0.5, -0.5), dt=None, steps=2,
        stiffness=W.StiffnessKind.VARIABLE, kp_min=50.0, kp_max=None,
        covariance=W.CovarianceKind.PAPER, samples=1, seed=3, noise_correlation=0.25, q0=a(0, 0, 0.6, 0.8),
    ),  # fmt: skip
    "Reproduction": W.WireReproduction(
        skill="reach", model_version=2, steps=2, dim=1, input_dim=1, frames=2, components=1,
        sample_count=1, t=a(0.01, 0.02), input=a(0.01, 0.02), attractor=a(1.0, 1.5),
        attractor_cov=a(0.25, 0.5), x=a(0.0, 0.125), dx=a(0.5, 1.0), ddx=a(50.0, 25.0),
        relevance=a(0.75, 0.25, 0.5, 0.5), relevance_axes=a(0.625, 0.375, 0.5, 0.5), activations=a(1.0, 1.0),
        stiffness_mode=W.StiffnessKind.CONSTANT, stiffness=a(), sample_attractor=a(1.25, 1.75),
        sample_x=a(0.0, 0.25), world_mu=a(0.5, 1.0), world_sigma=a(1.0, 0.5, 0.5, 2.0),
        q_attractor=a(0, 0, 0, 1, 0, 0, 0.6, 0.8),
        q_cov=a(0.5, 0, 0, 0, 0.25, 0, 0, 0, 0.125, 0.25, 0, 0, 0, 0.25, 0, 0, 0, 0.25),
        q=a(0, 0, 0, 1, 0, 0, 0.28, 0.96), omega=a(0, 0, 0, 0, 0, 0.5), q_relevance=a(0.5, 0.5, 0.875, 0.125),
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


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_golden_bytes_round_trip_byte_for_byte(name):
    cls = wire.MESSAGES[name]
    golden = (GOLDEN / f"{name}.bin").read_bytes()
    assert wire.encode(wire.decode_bytes(cls, golden)) == golden


def golden(name: str) -> bytearray:
    return bytearray((GOLDEN / f"{name}.bin").read_bytes())


def refusal(cls, data) -> str:
    with pytest.raises(ProtocolError) as e:
        wire.decode_bytes(cls, bytes(data))
    return str(e.value)


def test_a_wrong_schema_truncation_or_trailing_bytes_are_refused():
    up = golden("DemoUpload")
    with pytest.raises(ProtocolError, match="expected a skillspring/DemoUpload/3 payload"):
        wire.decode(W.DemoUpload, "application/octet-stream;skillspring/DemoAdded/1", bytes(up))
    for cut in (1, 9, len(up) - 1):
        with pytest.raises(ProtocolError, match="malformed"):
            wire.decode_bytes(W.DemoUpload, up[:cut])
    assert refusal(W.DemoUpload, up + b"\0") == "malformed skillspring/DemoUpload/3 payload: 1 bytes after the message"


def test_the_versions_before_relevance_axes_the_arm_and_orientation_are_refused():
    # Reproduction/2 and ReproducerTelemetry/3 added relevance_axes, ReproducerTelemetry/4 the
    # skill and effector; DemoUpload/3, ModelMessage/4, Reproduction/3 and ReproducerTelemetry/5
    # the orientation, Reproduction/4 its relevance and ReproduceRequest/2 the start q0: a sender
    # of an old layout is refused by its schema, not misread.
    olds = (("Reproduction", "Reproduction/1"), ("ReproducerTelemetry", "ReproducerTelemetry/2"),
            ("ReproducerTelemetry", "ReproducerTelemetry/3"), ("LoopStats", "LoopStats/1"),
            ("DemoUpload", "DemoUpload/2"), ("ModelMessage", "ModelMessage/3"),
            ("Reproduction", "Reproduction/2"), ("ReproducerTelemetry", "ReproducerTelemetry/4"),
            ("Reproduction", "Reproduction/3"), ("ReproduceRequest", "ReproduceRequest/1"))  # fmt: skip
    for name, old in olds:
        cls = wire.MESSAGES[name]
        with pytest.raises(ProtocolError, match=f"expected a {cls.SCHEMA} payload"):
            wire.decode(cls, f"application/octet-stream;skillspring/{old}", bytes(golden(name)))
    assert (W.WireReproduction.SCHEMA, W.ReproducerTelemetry.SCHEMA, W.DemoUpload.SCHEMA, W.ModelMessage.SCHEMA,
            W.ReproduceRequest.SCHEMA) == (
        "skillspring/Reproduction/4",
        "skillspring/ReproducerTelemetry/5",
        "skillspring/DemoUpload/3",
        "skillspring/ModelMessage/4",
        "skillspring/ReproduceRequest/2",
    )


def u64(n: int) -> bytes:
    return n.to_bytes(8, "little")


def test_a_claimed_string_length_beyond_the_payload_is_refused_naming_the_field():
    # The 24-byte query that aborted the trainer: dt, one frame name, a name of 2^44 bytes.
    attack = struct.pack("<d", 1.0) + u64(1) + u64(1 << 44)
    assert len(attack) == 24
    tracemalloc.start()
    try:
        message = refusal(W.DemoUpload, attack)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert message == (
        "malformed skillspring/DemoUpload/3 payload: at frame_names[0]: claims a length of "
        "17592186044416 but only 0 bytes remain"
    )
    assert peak < 1 << 20, f"{peak} bytes allocated to refuse a 24-byte payload"
    # The same inside a message's string field (the Rust test's second case).
    control = wire.encode(W.ReproducerControl(W.ControlCommand.SELECT_SKILL, 1.0, "reach"))
    assert refusal(W.ReproducerControl, control[:12] + u64((1 << 64) - 1)).endswith(
        "at skill: claims a length of 18446744073709551615 but only 0 bytes remain"
    )


def test_a_count_needs_its_items_minimum_bytes():
    # A Vec(F64) of n needs 8n bytes: 9 floats do not fit in the 64 bytes after a's count
    # (a's 4 floats, b's count and 2 floats, captured_ns).
    pose = golden("FramePose")
    assert pose[0:8] == u64(4) and len(pose) == 8 + 32 + 8 + 16 + 8
    pose[0:8] = u64(9)
    assert refusal(W.FramePose, pose) == (
        "malformed skillspring/FramePose/2 payload: at a: claims a length of 9 but only 64 bytes remain"
    )
    # Without its capture time a pose is cut short, naming the field.
    assert refusal(W.FramePose, golden("FramePose")[:-8]) == (
        "malformed skillspring/FramePose/2 payload: at captured_ns: needs 8 bytes but only 0 remain"
    )
    # A JobStatus takes at least 77 bytes (two empty strings, a bool, no warnings): two do not fit in 91.
    jobs = golden("JobList")
    assert jobs[0:8] == u64(1) and len(jobs) == 99
    jobs[0:8] = u64(2)
    assert refusal(W.JobList, jobs).endswith("at jobs: claims a length of 2 but only 91 bytes remain")
    # Of 2^60 floats, nothing is allocated before the refusal.
    pose[0:8] = u64(1 << 60)
    tracemalloc.start()
    try:
        refusal(W.FramePose, pose)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20


# Offsets in DemoUpload.bin: dt (8), frame_names (8 + 8+5 + 8+4), then the demo's samples, dim,
# t (8 + 16), x (8 + 32), dx, ddx, input_dim, input (8 each) and the frames' count.
FRAME_NAME_1 = 8 + 8 + 13 + 8  # the bytes of "goal"
FRAME_0 = 41 + 8 + 8 + 24 + 40 + 8 + 8 + 8 + 8 + 8  # frames[0].moving


def test_every_refusal_names_the_field_and_what_is_wrong():
    up = golden("DemoUpload")
    assert up[FRAME_NAME_1 : FRAME_NAME_1 + 4] == b"goal" and up[FRAME_0 : FRAME_0 + 9] == b"\0" + u64(4)
    bad = up.copy()
    bad[FRAME_NAME_1] = 0xFF
    assert refusal(W.DemoUpload, bad) == "malformed skillspring/DemoUpload/3 payload: at frame_names[1]: is not valid UTF-8"
    bad = up.copy()
    bad[FRAME_0] = 2
    assert refusal(W.DemoUpload, bad).endswith("at demo.frames[0].moving: 2 is not a bool (0 or 1)")
    bad = up.copy()
    bad[FRAME_0 + 1 : FRAME_0 + 9] = u64(1 << 44)
    after_count = len(up) - (FRAME_0 + 9)
    assert refusal(W.DemoUpload, bad).endswith(
        f"at demo.frames[0].a: claims a length of 17592186044416 but only {after_count} bytes remain"
    )

    train = golden("TrainRequest")  # components, kp, then kv's option tag
    assert refusal(W.TrainRequest, train[:12]) == (
        "malformed skillspring/TrainRequest/3 payload: at settings.kp: needs 8 bytes but only 4 remain"
    )
    train[16] = 7
    assert refusal(W.TrainRequest, train).endswith("at settings.kv: 7 is not an option tag (0 or 1)")

    control = golden("ReproducerControl")
    control[0] = 9
    assert refusal(W.ReproducerControl, control) == (
        "malformed skillspring/ReproducerControl/2 payload: at command: 9 is not a variant of ControlCommand"
    )
    error = golden("ErrorReply")
    error[0:4] = b"\xff" * 4
    assert refusal(W.ErrorReply, error).endswith("at code: 4294967295 is not a variant of ErrorCode")
    # ReproducerStatus: robot "arm" (8 + 3), skill "reach" (8 + 5), then the state's u32.
    status = golden("ReproducerStatus")
    assert status[24:28] == (4).to_bytes(4, "little")  # HoldingStale
    status[24:28] = (7).to_bytes(4, "little")
    assert refusal(W.ReproducerStatus, status) == (
        "malformed skillspring/ReproducerStatus/3 payload: at state: 7 is not a variant of ReproducerState"
    )


def mutations(data: bytes, rng: random.Random, count: int):
    """``count`` hostile variants of ``data``: bytes overwritten, 8-byte fields (lengths,
    counts) made huge or as long as the payload, bytes inserted and deleted."""
    huge = [(1 << 64) - 1, 1 << 63, 1 << 44, 1 << 32, len(data), len(data) + 1]
    for _ in range(count):
        b = bytearray(data)
        kind = rng.randrange(4)
        if kind == 0:
            for _ in range(rng.randint(1, 3)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif kind == 1 and len(b) >= 8:
            at = rng.randrange(len(b) - 7)
            b[at : at + 8] = u64(rng.choice(huge) if rng.random() < 0.7 else rng.getrandbits(64))
        elif kind == 2:
            at = rng.randrange(len(b) + 1)
            b[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        else:
            at = rng.randrange(len(b))
            del b[at : at + rng.randint(1, 8)]
        yield bytes(b)


def decodes(cls, payload: bytes) -> bool:
    """Whether hostile bytes decode; refused is a ProtocolError in the codec's words, and
    anything else (MemoryError, struct.error, UnicodeDecodeError...) fails the test."""
    try:
        m = wire.decode_bytes(cls, payload)
    except ProtocolError as e:
        assert str(e).startswith(f"malformed {cls.SCHEMA} payload: "), e
        return False
    # What decodes accounts for every byte: it encodes back to the same payload.
    assert wire.encode(m) == payload
    return True


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_hostile_bytes_decode_or_raise_protocol_error(name, capsys):
    cls = wire.MESSAGES[name]
    data = (GOLDEN / f"{name}.bin").read_bytes()
    truncated = [data[:cut] for cut in range(len(data))]
    assert not any(decodes(cls, p) for p in truncated)
    mutated = list(mutations(data, random.Random(name), 2000))
    refused = sum(not decodes(cls, p) for p in mutated)
    with capsys.disabled():
        print(
            f"\n{name}: {len(truncated) + len(mutated)} hostile payloads tried, "
            f"{len(truncated) + refused} refused (all {len(truncated)} truncations, "
            f"{refused} of {len(mutated)} mutations)",
            end="",
        )


def test_a_value_that_does_not_fit_its_wire_type_is_refused_naming_the_field():
    def encoding_error(message) -> str:
        with pytest.raises(InvalidInput) as e:  # an InvalidInput is a ValueError
            wire.encode(message)
        return str(e.value)

    assert encoding_error(W.DemoAdded(-1, 200)) == (
        "cannot encode skillspring/DemoAdded/1: at id: -1 does not fit in a u64 (0 to 2**64-1)"
    )
    assert encoding_error(W.DemoAdded(7, 1 << 64)).endswith("at samples: 18446744073709551616 does not fit in a u64 (0 to 2**64-1)")
    assert encoding_error(W.TrainAccepted(2.5)).endswith("at job: 2.5 is not an integer")
    settings = W.TrainingSettings(components=3, init=W.InputKind.TASK)
    assert encoding_error(W.TrainRequest(settings)).endswith("at settings.init: <InputKind.TASK: 2> is not a variant of InitKind")
    demo = dataclasses.replace(EXPECTED["DemoUpload"].demo, samples=-2)
    assert encoding_error(dataclasses.replace(EXPECTED["DemoUpload"], demo=demo)).endswith("at demo.samples: -2 does not fit in a u64 (0 to 2**64-1)")
    assert encoding_error(W.DemoUpload(0.5, "goal", demo)).endswith("at frame_names: 'goal' is not a sequence")
    assert encoding_error(W.FramePose(None, a(), 1)).endswith("at a: None is not a sequence")
    assert encoding_error(W.FramePose(a(1), a(0), 1.7e18)).endswith("at captured_ns: 1.7e+18 is not an integer")
    assert encoding_error(W.FramePose(a(1), a(0), -1)).endswith("at captured_ns: -1 does not fit in a u64 (0 to 2**64-1)")
    status = dataclasses.replace(EXPECTED["ReproducerStatus"], state=W.JobState.RUNNING)
    assert encoding_error(status).endswith("at state: <JobState.RUNNING: 1> is not a variant of ReproducerState")
    assert encoding_error(W.ErrorReply(W.ErrorCode.INTERNAL, None)).endswith("at message: None is not a string")
    # Non-finite numbers are valid f64s: refusing them is the services' business.
    nan = W.LoopStats(1, 0, math.nan, math.inf, -math.inf, 0.0, 0.0, 0.0, 0.0, 0)
    assert wire.decode_bytes(W.LoopStats, wire.encode(nan)).latency_p99_us == math.inf


LIFECYCLE = GOLDEN.parent / "src" / "lifecycle.rs"


def rust_reproducer_states() -> list[tuple[str, int]]:
    """The ``Name = N,`` lines of ``pub enum ReproducerState`` in proto/src/lifecycle.rs."""
    text = LIFECYCLE.read_text()
    m = re.search(r"pub enum ReproducerState\s*\{(.*?)\n\}", text, re.S)
    assert m, f"no `pub enum ReproducerState` in {LIFECYCLE}"
    body = re.sub(r"//[^\n]*", "", m.group(1))  # doc comments may hold `=` and commas
    variants = re.findall(r"^\s*([A-Za-z_]\w*)\s*(?:=\s*(\d+)\s*)?,", body, re.M)
    assert variants, f"no variants found in `pub enum ReproducerState` of {LIFECYCLE}"
    # bincode numbers the variants by their order; an explicit discriminant must agree.
    for i, (name, value) in enumerate(variants):
        assert value == "" or int(value) == i, f"{name} = {value} is not its position {i} in {LIFECYCLE}"
    return [(name, i) for i, (name, _) in enumerate(variants)]


def test_reproducer_state_names_and_values_are_the_rust_enums():
    rust = rust_reproducer_states()
    python = [(s.name, s.value) for s in W.ReproducerState]
    assert python == rust, f"skillspring.ReproducerState {python} != proto/src/lifecycle.rs {rust}"
    assert len(rust) == 7
    for name, value in rust:
        state = W.ReproducerState(value)
        assert W.ReproducerState[name] is state and str(state) == name and state.__doc__
        # Each travels as its u32 index: a status in every state round-trips.
        status = dataclasses.replace(EXPECTED["ReproducerStatus"], state=state)
        payload = wire.encode(status)
        assert payload[24:28] == value.to_bytes(4, "little")
        assert wire.decode_bytes(W.ReproducerStatus, payload).state is state
    assert [s.name for s in W.ReproducerState if s.drives] == ["Running", "Done"]
    assert [s.name for s in W.ReproducerState if s.advances_clock] == ["Running"]
    import skillspring as ss

    assert ss.ReproducerState is W.ReproducerState
    decoded = wire.decode_bytes(W.ReproducerStatus, golden("ReproducerStatus"))
    assert decoded.state.name == "HoldingStale"
