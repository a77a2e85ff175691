"""``Client.reproduce(..., q0=...)`` on a skill with orientation, against the real trainer on
loopback: the plan starts at rest in q0 (its first row one spring step from it), carries the
frames' relevance for the orientation, and equals ``skill reproduce --q0`` on the same model; a
bad q0, or one for a model without orientation, is refused by the trainer naming q0."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from conftest import BIN

import skillspring as ss

SKILL = BIN / "skill"

# 60 degrees about (1, 1, 1)/sqrt(3): x, y, z = sin 30 / sqrt(3), w = cos 30.
TURNED = np.array([0.5 / np.sqrt(3)] * 3 + [np.sqrt(0.75)])


def skill(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(SKILL), *map(str, args)], capture_output=True, text=True, check=True)


def synth(path, *extra) -> ss.Demos:
    """Generated 3-D reaches (6 demos, start and goal frames), as `skill synth` writes them."""
    skill("synth", "--task", "reach", "--dim", 3, "--demos", 6, "--samples", 100, "--no-distractor", *extra, "-o", path)
    return ss.load_demos(path)


def qmul(a, b):
    """The Hamilton product of quaternions ``x, y, z, w``."""
    (ax, ay, az, aw), (bx, by, bz, bw) = a, b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])  # fmt: skip


def qexp(u):
    """The unit quaternion Exp(u), |u| half the angle."""
    n = np.linalg.norm(u)
    return np.r_[np.sin(n) * u / n, np.cos(n)] if n > 0 else np.array([0.0, 0.0, 0.0, 1.0])


def same_rotation(a, b, tol) -> bool:
    return min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < tol


@pytest.fixture(scope="module")
def oriented(trainer, tmp_path_factory):
    """The skill `turn` trained by the trainer (K = 3, kbins) on reaches with the hand's q; the
    model and the first demo (its situation and start)."""
    path = tmp_path_factory.mktemp("turn") / "turn.demos.json"
    demos = synth(path, "--orientation")
    assert all(d.q is not None for d in demos.demos)
    with ss.Client(trainer.endpoint, timeout=10.0) as client:
        client.add_demos("turn", demos)
        model = client.train("turn", components=3, init="kbins", progress=False)
    assert model.mu_q is not None and model.mu_q.shape == (3, 2, 4)
    return model, demos.demos[0]


def test_reproduce_starts_at_q0_and_carries_the_orientations_relevance(client, oriented, tmp_path):
    model, first = oriented
    frames, x0 = first.frames, first.x[0]
    dt = 0.01
    for q0, start in ((None, np.array([0.0, 0.0, 0.0, 1.0])), (TURNED, TURNED)):
        plan = client.reproduce("turn", frames, x0, q0=q0)
        n = plan.t.size
        assert plan.q.shape == (n, 4) and plan.omega.shape == (n, 3) and plan.q_relevance.shape == (n, 2)
        # The first row is the state one step from q0 at rest: q_1 = Exp(omega_1 dt / 2) q0.
        expected = qmul(qexp(plan.omega[0] * dt / 2), start)
        assert same_rotation(plan.q[0], expected, 1e-9), f"{plan.q[0]} is not one step from {start}"
        assert np.allclose(plan.q_relevance.sum(axis=1), 1.0, atol=1e-9)
        assert np.all((plan.q_relevance >= 0) & (plan.q_relevance <= 1))
        print(f"q0 {start}: q_relevance start {plan.q_relevance[0].round(3)}, end {plan.q_relevance[-1].round(3)}")
    assert not same_rotation(client.reproduce("turn", frames, x0).q[0], plan.q[0], 1e-3)

    # The same as `skill reproduce --q0` on the trainer's model, to the last bit.
    model.save(tmp_path / "turn.model.json")
    ss.save_frames(tmp_path / "s.frames.json", frames)
    skill("reproduce", tmp_path / "turn.model.json", "--frames", tmp_path / "s.frames.json",
          "--x0=" + ",".join(map(repr, x0.tolist())), "--q0=" + ",".join(map(repr, TURNED.tolist())),
          "-o", tmp_path / "r.repro.json")  # fmt: skip
    ref = ss.Reproduction.load(tmp_path / "r.repro.json")
    for name in ("x", "q_attractor", "q_cov", "q", "omega", "q_relevance"):
        assert np.array_equal(getattr(plan, name), getattr(ref, name)), name
    # save_npz keeps it.
    plan.save_npz(tmp_path / "plan.npz")
    assert np.array_equal(ss.Reproduction.load(tmp_path / "plan.npz").q_relevance, plan.q_relevance)


@pytest.mark.parametrize(
    "q0, says",
    [
        ([0, 0, 1], "q0 has 3 numbers: a quaternion is x,y,z,w"),
        ([0, 0, 0, 2], "norm 2.0000: not a unit quaternion within 1 %"),
        ([0, 0, 0, 0], "norm 0.0000: not a unit quaternion within 1 %"),
    ],
)
def test_a_bad_q0_is_refused_by_the_trainer_naming_it(client, oriented, q0, says):
    _, first = oriented
    with pytest.raises(ss.BadRequest, match=says):
        client.reproduce("turn", first.frames, first.x[0], q0=q0)


def test_q0_is_checked_before_sending_and_refused_for_a_model_without_orientation(client, oriented, tmp_path):
    _, first = oriented
    with pytest.raises(ss.InvalidInput, match="q0 holds NaN"):
        client.reproduce("turn", first.frames, first.x[0], q0=[0, 0, np.nan, 1])
    plain = synth(tmp_path / "plain.demos.json")
    client.add_demos("plain-turn", plain)
    client.train("plain-turn", components=3, init="kbins", progress=False)
    start = plain.demos[0]
    with pytest.raises(ss.BadRequest, match="the model has no orientation"):
        client.reproduce("plain-turn", start.frames, start.x[0], q0=[0, 0, 0, 1])
    without = client.reproduce("plain-turn", start.frames, start.x[0])
    assert without.q is None and without.q_relevance is None
