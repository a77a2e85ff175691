"""The orientation on every way a client carries it (issue 26): a demo's ``q``, a model's
``mu_q``, a reproduction's ``q_attractor``, ``q_cov``, ``q`` and ``omega``, telemetry's ``q`` and
``q_attractor``; through the wire codec, the JSON and ``.npz`` files and ``Client.add_demo``. A
step that dropped it would leave None (or the Rust golden values) behind."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import GOLDEN

import skillspring as ss
from skillspring import wire
from skillspring.data import Demo, Model, Reproduction, Telemetry
from skillspring.errors import InvalidInput


def golden(name: str) -> wire.Message:
    return wire.decode_bytes(wire.MESSAGES[name], (GOLDEN / f"{name}.bin").read_bytes())


def turning(n: int = 5) -> np.ndarray:
    """n unit quaternions turning about z by up to 90 degrees, the last sign flipped."""
    half = np.linspace(0.0, np.pi / 4, n)
    q = np.c_[np.zeros(n), np.zeros(n), np.sin(half), np.cos(half)]
    q[-1] *= -1
    return q


def demo_with_q() -> Demo:
    x = np.c_[np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)]
    return Demo.checked(x, [(np.eye(3), np.zeros(3))], q=turning())


def test_a_demo_keeps_its_q_through_the_wire_and_the_demos_file(tmp_path):
    d = demo_with_q()
    up = wire.DemoUpload(0.01, ["start"], d.to_wire(), 7)
    back = Demo.from_wire(wire.decode(wire.DemoUpload, wire.DemoUpload.encoding(), wire.encode(up)).demo)
    assert np.array_equal(back.q, turning()) and np.array_equal(back.x, d.x)
    path = tmp_path / "turn.demos.json"
    ss.save_demos(path, [d], dt=0.01, frame_names=["start"])
    assert json.loads(path.read_text())["demos"][0]["q"] == turning().tolist()
    assert np.array_equal(ss.load_demos(path).demos[0].q, turning())
    # Without q the file has no key and the demo none.
    plain = Demo.checked(d.x, d.frames)
    ss.save_demos(path, [plain], dt=0.01, frame_names=["start"])
    assert "q" not in json.loads(path.read_text())["demos"][0]
    assert ss.load_demos(path).demos[0].q is None
    assert plain.to_wire().q.size == 0


@pytest.mark.parametrize(
    "q, says",
    [
        (np.r_[turning()[:4], [[0, 0, 0, 1.02]]], "q at sample 4 is not a unit quaternion within 1 % (length 1.02)"),
        (np.r_[turning()[:2], [[0, 0, np.nan, 1]], turning()[3:]], "q holds NaN or infinite numbers"),
        (turning()[:, :3], "q must have 4 columns"),
        (turning()[:4], "q has 4 rows but x has 5"),
    ],
)
def test_a_bad_q_is_refused_saying_why(q, says):
    d = demo_with_q()
    with pytest.raises(InvalidInput) as e:
        Demo.checked(d.x, d.frames, q=q)
    assert says in str(e.value)


def test_a_model_keeps_mu_q_and_its_wider_sigma_through_its_file(tmp_path):
    m = Model.from_wire(golden("ModelMessage"))
    assert m.mu_q.shape == (1, 1, 4) and m.sigma.shape == (1, 1, 5, 5)
    m.save(tmp_path / "m.model.json")
    assert json.loads((tmp_path / "m.model.json").read_text())["mu_q"] == [[[0, 0.6, 0, 0.8]]]
    back = Model.load(tmp_path / "m.model.json")
    assert np.array_equal(back.mu_q, m.mu_q) and np.array_equal(back.sigma, m.sigma)
    # A model without orientation is written without the key, as before.
    m.mu_q, m.sigma = None, m.sigma[:, :, :2, :2]
    m.save(tmp_path / "plain.model.json")
    assert "mu_q" not in json.loads((tmp_path / "plain.model.json").read_text())
    assert Model.load(tmp_path / "plain.model.json").mu_q is None


ORIENTATION = ("q_attractor", "q_cov", "q", "omega", "q_relevance")


def test_a_reproduction_keeps_its_orientation_through_npz_and_json(tmp_path):
    r = Reproduction.from_wire(golden("Reproduction"))
    r.save_npz(tmp_path / "r.npz")
    back = Reproduction.load(tmp_path / "r.npz")
    for name in ORIENTATION:
        assert np.array_equal(getattr(back, name), getattr(r, name)), name
    # The file `skill reproduce -o` writes (docs/formats.md), read back.
    doc = {name: getattr(r, name).tolist() for name in ("t", "input", "attractor", "attractor_cov", "x", "dx",
                                                        "ddx", "relevance", "activations", *ORIENTATION)}  # fmt: skip
    doc["stiffness_mode"] = "constant"
    (tmp_path / "r.repro.json").write_text(json.dumps(doc))
    from_json = Reproduction.load(tmp_path / "r.repro.json")
    assert from_json.q_cov.shape == (2, 3, 3) and np.array_equal(from_json.q, r.q)
    assert np.array_equal(from_json.omega, r.omega) and np.array_equal(from_json.q_attractor, r.q_attractor)
    # Without orientation: None from JSON and from an .npz of before (no such arrays in it).
    for name in ORIENTATION:
        del doc[name]
    (tmp_path / "plain.repro.json").write_text(json.dumps(doc))
    plain = Reproduction.load(tmp_path / "plain.repro.json")
    assert all(getattr(plain, name) is None for name in ORIENTATION)
    old = {k: v for k, v in np.load(tmp_path / "r.npz").items() if k not in ORIENTATION}
    np.savez(tmp_path / "old.npz", **old)
    assert all(getattr(Reproduction.load(tmp_path / "old.npz"), name) is None for name in ORIENTATION)


def test_telemetry_keeps_the_hands_q_and_the_orientation_attractor():
    t = Telemetry.from_wire(golden("ReproducerTelemetry"))
    assert t.q.tolist() == [0, 0, 0, 1] and t.q_attractor.tolist() == [0, 0.6, 0, 0.8]
    m = golden("ReproducerTelemetry")
    m.q = m.q_attractor = np.zeros(0)
    plain = Telemetry.from_wire(wire.decode_bytes(type(m), wire.encode(m)))
    assert plain.q is None and plain.q_attractor is None


def test_add_demo_sends_q(monkeypatch):
    sent = []

    def ask(self, key, reply, message=None, **_):
        sent.append(wire.decode(type(message), message.encoding(), wire.encode(message)))
        return wire.DemoAdded(1, message.demo.samples)

    monkeypatch.setattr(ss.Client, "_ask", ask)
    client = ss.Client.__new__(ss.Client)  # no session: _ask is the only way out
    client.keys, client._frame_order = ss.Keys(), {}
    d = demo_with_q()
    assert client.add_demo("turn", d.x, frames=[(np.eye(3), np.zeros(3))], q=turning(), dt=0.01,
                           frame_names=["start"]) == 1  # fmt: skip
    assert np.array_equal(sent[0].demo.q, turning().reshape(-1))
    assert sent[0].SCHEMA == "skillspring/DemoUpload/3"
