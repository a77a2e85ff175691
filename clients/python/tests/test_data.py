"""From wire messages to what a user holds (data.py's ``from_wire``), against messages that
encode well but lie about their sizes: each golden message (proto/golden/*.bin) with one size or
array changed, encoded and decoded again as a reply would be, must be refused with a
ProtocolError naming the message and the field, before numpy reshapes or allocates anything.
Then the subscription callback on zenoh's thread, which must drop such samples and go on."""

from __future__ import annotations

import re
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import GOLDEN

from skillspring import wire
from skillspring.data import Demo, Model, Reproduction, Telemetry
from skillspring.errors import ProtocolError
from skillspring.subscription import _Updates

W = wire
HUGE = 1 << 40

# What a user gets from each message that carries flat arrays.
CONVERT = {
    "DemoUpload": lambda m: Demo.from_wire(m.demo),
    "ModelMessage": Model.from_wire,
    "Reproduction": Reproduction.from_wire,
    "ReproducerTelemetry": Telemetry.from_wire,
}


def golden(name: str) -> wire.Message:
    return wire.decode_bytes(wire.MESSAGES[name], (GOLDEN / f"{name}.bin").read_bytes())


def altered(name: str, path: str, value) -> wire.Message:
    """The golden message with the field at ``path`` (``demo.frames[1].a``) set to ``value``,
    encoded and decoded: well-formed bytes, as the client would receive them."""
    m = altered_message(golden(name), path, value)
    return wire.decode_bytes(type(m), wire.encode(m))


def altered_message(m: wire.Message, path: str, value) -> wire.Message:
    """``m`` with the field at ``path`` set to ``value``."""
    *parents, leaf = re.findall(r"\w+|\[\d+\]", path)
    at = m
    for p in parents:
        at = at[int(p[1:-1])] if p.startswith("[") else getattr(at, p)
    setattr(at, leaf, value)
    return m


def test_the_golden_messages_convert_to_their_shapes():
    demo = CONVERT["DemoUpload"](golden("DemoUpload"))
    assert demo.x.shape == (2, 2) and demo.t.shape == (2,) and demo.dx is None and demo.input is None
    assert [(f.A.shape, f.b.shape) for f in demo.frames] == [((2, 2), (2,)), ((2, 2, 2), (2, 2))]
    assert demo.q.shape == (2, 4) and demo.q[1].tolist() == [0, 0, -0.6, -0.8]
    model = CONVERT["ModelMessage"](golden("ModelMessage"))
    # With orientation: sigma over V + 3, the orientation means K x P x 4.
    assert (model.priors.shape, model.mu.shape, model.sigma.shape) == ((1,), (1, 1, 2), (1, 1, 5, 5))
    assert model.mu_q.tolist() == [[[0, 0.6, 0, 0.8]]] and model.sigma[0, 0, 4, 4] == 4.0
    assert (model.components, model.dim, model.input_min.shape) == (1, 1, (1,))
    r = CONVERT["Reproduction"](golden("Reproduction"))
    assert (r.t.shape, r.input.shape, r.attractor_cov.shape, r.relevance.shape) == ((2,), (2, 1), (2, 1, 1), (2, 2))
    assert (r.sample_x.shape, r.world_mu.shape, r.world_sigma.shape) == ((1, 2, 1), (1, 2), (1, 2, 2))
    assert r.stiffness_mode == "constant" and r.stiffness is None
    # r_jd: (N, P, D), each step's axis summing to 1 over the frames.
    assert r.relevance_axes.shape == (2, 2, 1) and np.allclose(r.relevance_axes.sum(axis=1), 1.0)
    assert r.relevance_axes[0, :, 0].tolist() == [0.625, 0.375]
    assert (r.q_attractor.shape, r.q_cov.shape, r.q.shape, r.omega.shape) == ((2, 4), (2, 3, 3), (2, 4), (2, 3))
    assert r.q[1].tolist() == [0, 0, 0.28, 0.96] and r.q_cov[0, 2, 2] == 0.125 and r.omega[1, 2] == 0.5
    telemetry = CONVERT["ReproducerTelemetry"](golden("ReproducerTelemetry"))
    assert telemetry.attractor_cov.shape == telemetry.stiffness.shape == (2, 2)
    assert telemetry.relevance_axes.shape == (2, 2) and np.allclose(telemetry.relevance_axes.sum(axis=0), 1.0)
    assert telemetry.relevance_axes[:, 0].tolist() == [0.125, 0.875]
    assert telemetry.state is W.ReproducerState.Running and telemetry.state.name == "Running"
    assert isinstance(telemetry, Telemetry)
    assert telemetry.q.tolist() == [0, 0, 0, 1] and telemetry.q_attractor.tolist() == [0, 0.6, 0, 0.8]
    assert telemetry.orientation_residual.tolist() == [0.5, 0.25]


def test_without_orientation_the_orientation_fields_are_none():
    for name, fields in [("DemoUpload", ["demo.q"]), ("ModelMessage", ["model.mu_q"]),
                         ("Reproduction", ["q_attractor", "q_cov", "q", "omega"]),
                         ("ReproducerTelemetry", ["q", "q_attractor", "orientation_residual"])]:  # fmt: skip
        m = golden(name)
        for path in fields:
            m = altered_message(m, path, np.zeros(0))
        if name == "ModelMessage":
            m.model.sigma = np.array([1.0, 0.25, 0.25, 2.0])
        held = CONVERT[name](wire.decode_bytes(type(m), wire.encode(m)))
        for path in fields:
            assert getattr(held, path.split(".")[-1]) is None, f"{name} {path}"


def wrong_size(name: str, path: str, refusal: str, per_unit: int = 1, values=(0, 3, HUGE)) -> list:
    """The size at ``path`` set to each of ``values`` in turn, refused as ``refusal`` says with
    ``{}`` the product of the sizes the first misfitting array needs: ``per_unit`` times the size."""
    return [(name, path, v, refusal.format(v * per_unit)) for v in values]


# (message, field changed, its new value, the refusal after `malformed <schema> payload: `).
# Golden sizes: the demo N=2, D=2, U=0; the model K=1, P=1, V=2, U=1; the reproduction N=2,
# D=1, U=1, P=2, K=1, S=1; the telemetry D=2 (len(x)).
CASES = [
    *wrong_size("DemoUpload", "demo.samples", "demo.t has 2 numbers but samples = {}"),
    *wrong_size("DemoUpload", "demo.dim", "demo.x has 4 numbers but samples * dim = {}", 2),
    ("DemoUpload", "demo.input_dim", HUGE, None),  # no input sent: none, whatever its width
    ("DemoUpload", "demo.input", np.ones(2), "demo.input has 2 numbers but samples * input_dim = 0"),
    ("DemoUpload", "demo.dx", np.ones(3), "demo.dx has 3 numbers but samples * dim = 4"),
    ("DemoUpload", "demo.frames[0].b", np.ones(3), "demo.frames[0].b has 3 numbers but dim = 2"),
    # A moving frame has one pose per sample, not any number of them.
    ("DemoUpload", "demo.frames[1].a", np.ones(4), "demo.frames[1].a has 4 numbers but samples * dim * dim = 8"),
    *wrong_size("ModelMessage", "model.components", "model.priors has 1 number but components = {}", values=(0, 2, HUGE)),
    *wrong_size("ModelMessage", "model.frames", "model.mu has 2 numbers but components * frames * dim = {}", 2),
    *wrong_size("ModelMessage", "model.dim", "model.mu has 2 numbers but components * frames * dim = {}"),
    ("ModelMessage", "model.sigma", np.ones(3), "model.sigma has 3 numbers but components * frames * (dim + 3) * (dim + 3) = 25"),
    # The orientation dropped but its covariances kept, or another count of quaternions.
    ("ModelMessage", "model.mu_q", np.ones(0), "model.sigma has 25 numbers but components * frames * dim * dim = 4"),
    ("ModelMessage", "model.mu_q", np.ones(8), "model.mu_q has 8 numbers but components * frames * 4 = 4"),
    ("DemoUpload", "demo.q", np.ones(7), "demo.q has 7 numbers but samples * 4 = 8"),
    ("ModelMessage", "model.frame_names", ["goal", "start"], "model.frame_names has 2 names but frames = 1"),
    *wrong_size("ModelMessage", "model.input_dim", "model.input_min has 1 number but input_dim = {}", values=(0, 2)),
    ("ModelMessage", "model.input_dim", HUGE, "model.input_dim = 1099511627776 is more than dim = 2 (V = U + D)"),
    ("ModelMessage", "model.input_max", np.ones(2), "model.input_max has 2 numbers but input_dim = 1"),
    *wrong_size("Reproduction", "steps", "t has 2 numbers but steps = {}"),
    *wrong_size("Reproduction", "dim", "attractor has 2 numbers but steps * dim = {}", 2),
    *wrong_size("Reproduction", "input_dim", "input has 2 numbers but steps * input_dim = {}", 2),
    *wrong_size("Reproduction", "frames", "relevance has 4 numbers but steps * frames = {}", 2),
    *wrong_size("Reproduction", "components", "activations has 2 numbers but steps * components = {}", 2),
    *wrong_size("Reproduction", "sample_count", "sample_attractor has 2 numbers but sample_count * steps * dim = {}", 2),
    ("Reproduction", "x", np.ones(5), "x has 5 numbers but steps * dim = 2"),
    ("Reproduction", "relevance_axes", np.ones(3), "relevance_axes has 3 numbers but steps * frames * dim = 4"),
    ("Reproduction", "relevance_axes", np.ones(0), "relevance_axes has 0 numbers but steps * frames * dim = 4"),
    ("Reproduction", "stiffness_mode", W.StiffnessKind.VARIABLE, "stiffness has 0 numbers but steps * dim * dim = 2"),
    ("Reproduction", "stiffness", np.ones(2), "stiffness has 2 numbers but constant stiffness sends none"),
    ("Reproduction", "q_attractor", np.ones(3), "q_attractor has 3 numbers but steps * 4 = 8"),
    ("Reproduction", "q_cov", np.ones(9), "q_cov has 9 numbers but steps * 3 * 3 = 18"),
    ("Reproduction", "q", np.ones(4), "q has 4 numbers but steps * 4 = 8"),
    ("Reproduction", "omega", np.ones(2), "omega has 2 numbers but steps * 3 = 6"),
    ("ReproducerTelemetry", "q", np.ones(3), "q has 3 numbers but (x, y, z, w) = 4"),
    ("ReproducerTelemetry", "q_attractor", np.ones(5), "q_attractor has 5 numbers but (x, y, z, w) = 4"),
    ("Reproduction", "world_sigma", np.ones(3), "world_sigma has 3 numbers but components * (input_dim + dim) * (input_dim + dim) = 4"),
    ("ReproducerTelemetry", "x", np.ones(3), "attractor has 2 numbers but len(x) = 3"),
    ("ReproducerTelemetry", "attractor_cov", np.ones(3), "attractor_cov has 3 numbers but len(x) * len(x) = 4"),
    ("ReproducerTelemetry", "stiffness", np.ones(0), "stiffness has 0 numbers but len(x) * len(x) = 4"),
    ("ReproducerTelemetry", "relevance_axes", np.ones(3), "relevance_axes has 3 numbers but len(relevance) * len(x) = 4"),
    ("ReproducerTelemetry", "relevance", np.ones(3), "relevance_axes has 4 numbers but len(relevance) * len(x) = 6"),
]  # fmt: skip


@pytest.mark.parametrize("name, path, value, refusal", CASES, ids=lambda v: f"{v}"[:40])
def test_sizes_that_do_not_fit_the_arrays_are_refused_naming_the_field(name, path, value, refusal):
    m = altered(name, path, value)
    if refusal is None:
        CONVERT[name](m)
        return
    tracemalloc.start()
    try:
        with pytest.raises(ProtocolError) as e:
            CONVERT[name](m)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(e.value) == f"malformed {type(m).SCHEMA} payload: {refusal}"
    assert peak < 1 << 20, f"{peak} bytes allocated to refuse a {len(wire.encode(m))}-byte message"


def empty_reproduction(**sizes) -> W.WireReproduction:
    """The golden reproduction with no steps and no samples: every per-step array empty."""
    r = golden("Reproduction")
    per_step = ["t", "input", "attractor", "attractor_cov", "x", "dx", "ddx", "relevance", "relevance_axes", "activations",
                "q_attractor", "q_cov", "q", "omega", "q_relevance"]  # fmt: skip
    for name in per_step + ["sample_attractor", "sample_x"]:
        setattr(r, name, np.zeros(0))
    for name, value in {"steps": 0, "sample_count": 0, **sizes}.items():
        setattr(r, name, value)
    return wire.decode_bytes(W.WireReproduction, wire.encode(r))


def test_empty_arrays_take_their_shape_but_not_a_shape_numpy_cannot_make():
    r = Reproduction.from_wire(empty_reproduction())
    shapes = (r.x.shape, r.attractor_cov.shape, r.relevance_axes.shape, r.sample_x.shape, r.world_mu.shape)
    assert shapes == ((0, 1), (0, 1, 1), (0, 2, 1), (0, 0, 1), (1, 2))
    # 0 steps times any dim is 0 numbers, yet numpy refuses a (0, 2**40, 2**40) array.
    huge = empty_reproduction(dim=HUGE, components=0, world_mu=np.zeros(0), world_sigma=np.zeros(0))
    with pytest.raises(ProtocolError) as e:
        Reproduction.from_wire(huge)
    assert str(e.value) == (
        "malformed skillspring/Reproduction/4 payload: attractor: steps * dim = 0 * 1099511627776 "
        "is too large a shape, even for no numbers"
    )


class FakeSession:
    """Just enough of a zenoh session for a subscription: the callback, to deliver samples."""

    def declare_subscriber(self, key, callback):
        self.deliver = callback
        return SimpleNamespace(undeclare=lambda: None)


def sample(payload: bytes, encoding: str = W.ReproducerTelemetry.encoding()):
    return SimpleNamespace(encoding=encoding, payload=SimpleNamespace(to_bytes=lambda: payload))


def test_a_subscription_drops_and_counts_what_does_not_decode_or_convert():
    good = (GOLDEN / "ReproducerTelemetry.bin").read_bytes()
    misshaped = wire.encode(altered("ReproducerTelemetry", "attractor_cov", np.ones(3)))
    seen = []
    session = FakeSession()
    updates = _Updates(session, "telemetry", W.ReproducerTelemetry, Telemetry.from_wire, callback=seen.append)
    for s in (sample(good), sample(good[:-1]), sample(misshaped), sample(good, "text/plain"), sample(good)):
        session.deliver(s)  # raises nothing: it runs on zenoh's thread
    assert updates.errors == 3 and len(seen) == 2
    assert all(t.attractor_cov.shape == (2, 2) for t in seen)

    # Not only ProtocolError: whatever a conversion raises (here a bug, or memory running out).
    def convert(m):
        raise {0.01: MemoryError, 0.02: ZeroDivisionError}.get(m.t, KeyError)()

    updates = _Updates(session, "telemetry", W.ReproducerTelemetry, convert)
    for t in (0.01, 0.02, 0.03):
        session.deliver(sample(wire.encode(altered("ReproducerTelemetry", "t", t))))
    assert updates.errors == 3 and updates.get(0.0) is None


# ---- messages that name the culprit (no service: the client's checks, before sending) ----

ROT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
START, GOAL = (np.eye(3), np.array([0.0, 0.0, 0.1])), (ROT, np.array([0.6, 0.2, 0.1]))


class Sent(Exception):
    """What the client would have sent (raised by a stand-in for ``Client._ask``)."""

    def __init__(self, request):
        self.request = request


@pytest.fixture
def offline(monkeypatch):
    """A client with no endpoints whose queries are captured: the model and the skill's demos
    are those of a 3-D skill with frames start, goal."""
    import skillspring as ss

    with ss.Client(None, timeout=1) as c:
        model = SimpleNamespace(dim=3, frame_names=["start", "goal"])
        monkeypatch.setattr(c, "model", lambda *a, **k: model)
        monkeypatch.setattr(c, "demos", lambda *a, **k: SimpleNamespace(dt=0.01, frame_names=["start", "goal"]))

        def ask(key, reply, request=None, parameters="", timeout=None):
            raise Sent(request)

        monkeypatch.setattr(c, "_ask", ask)
        yield c


def reach(n: int = 200) -> np.ndarray:
    return np.linspace(START[1], GOAL[1], n)


def test_a_transposed_x_is_named_with_the_shape_expected(offline):
    import skillspring as ss

    x = reach()
    with pytest.raises(ss.InvalidInput) as e:
        offline.add_demo("reach", x.T, frames=[START, GOAL], dt=0.01, frame_names=["start", "goal"])
    print(e.value)
    assert str(e.value) == "x must be N x 3 (samples x dimension), got shape (3, 200): transposed?"
    with pytest.raises(ss.InvalidInput, match=r"x must be N x 3 \(samples x dimension\), got shape \(200, 2\) \(D = 3"):
        Demo.checked(x[:, :2], [START, GOAL])
    # A frame that disagrees with the others is named (by name when given as a dict).
    with pytest.raises(ss.InvalidInput, match="frame `goal` A must be 3 x 3|frame `goal` A must have 3 columns"):
        offline.add_demo("reach", x, frames={"start": START, "goal": (np.eye(2), [0, 0])}, dt=0.01)


def test_a_wrong_size_x0_is_named_with_the_models_dimension(offline):
    import skillspring as ss

    for frames in ([START, GOAL], {"start": START, "goal": GOAL}):
        with pytest.raises(ss.InvalidInput) as e:
            offline.reproduce("reach", frames, x0=[0.0, 0.0])
        print(e.value)
        assert str(e.value) == "x0 must have 3 numbers (the model's dimension D), got 2"
    # The right x0 goes out.
    with pytest.raises(Sent) as sent:
        offline.reproduce("reach", [START, GOAL], x0=[0.0, 0.0, 0.1])
    assert sent.value.request.x0.tolist() == [0.0, 0.0, 0.1]


def test_frames_given_by_name_in_another_order_are_put_in_the_skills_order(offline):
    import skillspring as ss

    swapped = {"goal": GOAL, "start": START}
    with pytest.raises(Sent) as sent:
        offline.reproduce("reach", swapped, x0=[0.0, 0.0, 0.1])
    assert [f.b.tolist() for f in sent.value.request.frames] == [START[1].tolist(), GOAL[1].tolist()]
    with pytest.raises(Sent) as sent:
        offline.add_demo("reach", reach(), frames=swapped, dt=0.01)
    upload = sent.value.request
    assert upload.frame_names == ["start", "goal"]
    assert [f.b.tolist() for f in upload.demo.frames] == [START[1].tolist(), GOAL[1].tolist()]
    # Unknown and missing names are refused, named.
    for call in (lambda f: offline.reproduce("reach", f, x0=[0.0, 0.0, 0.1]),
                 lambda f: offline.add_demo("reach", reach(), frames=f, dt=0.01)):  # fmt: skip
        with pytest.raises(ss.InvalidInput, match="frames are start, goal; missing start; unknown begin"):
            call({"goal": GOAL, "begin": START})


def test_model_and_telemetry_reprs_are_short():
    import dataclasses

    m = Model.from_wire(golden("ModelMessage"))
    k, p, v = 40, 3, 7  # a large model: 40 components, 3 frames, V = 7
    big = dataclasses.replace(m, priors=np.full(k, 1 / k), mu=np.zeros((k, p, v)), sigma=np.zeros((k, p, v, v)),
                              frame_names=["start", "goal", "other_hand"], input_dim=1)  # fmt: skip
    for model in (m, big):
        text = repr(model)
        print(f"{len(text)} characters: {text}")
        assert len(text) < 300
    assert "K=40, D=6, U=1, frames=[start, goal, other_hand]" in repr(big)
    assert f"skill={m.skill!r}, version={m.version}" in repr(m)
    t = Telemetry.from_wire(golden("ReproducerTelemetry"))
    text = repr(t)
    print(f"{len(text)} characters: {text}")
    assert len(text) < 300 and f"skill={t.skill!r}" in text and f"state={t.state.name}" in text


def test_a_plan_whose_first_attractor_is_far_from_x0_is_warned_about():
    def plan(first_attractor):
        x = np.linspace([0.0, 0.0], [1.0, 0.0], 11)  # the motion goes 1 from x0 = (0, 0)
        attractor = np.array([first_attractor, *x[1:]])
        return SimpleNamespace(x=x, attractor=attractor)

    near = Reproduction.far_start_warning(plan([0.2, 0.0]), [0.0, 0.0])
    far = Reproduction.far_start_warning(plan([0.0, 0.3]), [0.0, 0.0])
    assert near is None
    assert far is not None and "first attractor is 0.3000 from x0, more than 25%" in far, far
    # Another D than the plan's is not this check's to judge.
    assert Reproduction.far_start_warning(plan([0.0, 0.3]), [0.0, 0.0, 0.0]) is None
