"""Every call of the client against the real trainer (and, in test_live.py, reproducer and
joint-sim) on loopback: the numbers must equal what the `skill` CLI computes offline from the
same data, and every refusal must arrive as the right typed exception."""

from __future__ import annotations

import json
import math
import subprocess
import time
import warnings

import numpy as np
import pytest
from conftest import BIN, Service, free_port, wait_until

import skillspring as ss

SKILL = BIN / "skill"


def skill(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(SKILL), *map(str, args)], capture_output=True, text=True, check=True)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """A synthetic 2-D reaching data set (start and goal frames) written by `skill synth`."""
    path = tmp_path_factory.mktemp("synth") / "reach.demos.json"
    skill("synth", "--dim", 2, "--demos", 4, "--samples", 120, "--no-distractor", "--seed", 3, "-o", path)
    return path


def test_demos_are_added_listed_fetched_and_deleted(client, synth, tmp_path):
    demos = ss.load_demos(synth)
    first = demos.demos[0]
    frames = dict(zip(demos.frame_names, first.frames))
    id1 = client.add_demo("crud", first.x, frames=frames, dt=demos.dt)
    ids = client.add_demos("crud", ss.Demos(demos.dt, demos.frame_names, demos.demos[1:]))
    assert [id1, *ids] == [1, 2, 3, 4]
    # Later demos take dt and the frame names from the skill.
    id5 = client.add_demo("crud", first.x, dx=np.gradient(first.x, demos.dt, axis=0), frames=first.frames)
    info = client.demos("crud")
    assert (info.dt, info.frame_names) == (demos.dt, demos.frame_names)
    assert [(d.id, d.samples, d.dim) for d in info.demos] == [(i, 120, 2) for i in range(1, 6)]
    back = client.demo("crud", 2)
    assert np.array_equal(back.x, demos.demos[1].x)
    assert all(np.array_equal(f.A, g.A) and np.array_equal(f.b, g.b) for f, g in zip(back.frames, demos.demos[1].frames))
    assert client.demo("crud", id5).dx is not None
    client.delete_demo("crud", id5)
    assert [d.id for d in client.demos("crud").demos] == [1, 2, 3, 4]
    with pytest.raises(ss.NotFound, match="no demo 5"):
        client.demo("crud", id5)
    with pytest.raises(ss.NotFound):
        client.delete_demo("crud", 99)
    # Download, save, load: the file reads back as what was stored (exact floats).
    path = tmp_path / "back.demos.json"
    ss.save_demos(path, client.download_demos("crud"))
    again = ss.load_demos(path)
    assert all(np.array_equal(a.x, b.x) for a, b in zip(again.demos, demos.demos))
    assert json.loads(path.read_text())["frames"] == demos.frame_names


def test_a_demos_orientation_goes_to_the_trainer_and_back(client):
    n = 50
    x = np.c_[np.linspace(0, 0.3, n), np.zeros(n), np.zeros(n)]
    half = np.linspace(0, np.pi / 4, n)
    q = np.c_[np.zeros(n), np.zeros(n), np.sin(half), np.cos(half)]
    q[1::2] *= -1  # q and -q are one rotation: signs may flip between samples
    frames = {"start": (np.eye(3), x[0]), "goal": (np.eye(3), x[-1])}
    id = client.add_demo("turn", x, frames=frames, q=q, dt=0.01)
    back = client.demo("turn", id)
    assert np.array_equal(back.q, q) and np.array_equal(back.x, x)


def test_a_repeated_request_id_stores_the_demo_once(client, synth, monkeypatch):
    demos = ss.load_demos(synth)
    d = demos.demos[0]
    frames = dict(zip(demos.frame_names, d.frames))
    first = client.add_demo("once", d.x, frames=frames, dt=demos.dt, request_id=1234)
    assert client.add_demo("once", d.x, frames=frames, dt=demos.dt, request_id=1234) == first
    second = client.add_demo("once", d.x, frames=frames, dt=demos.dt)  # a fresh random id
    assert second == first + 1
    with pytest.raises(ss.InvalidInput, match="request_id"):
        client.add_demo("once", d.x, frames=frames, dt=demos.dt, request_id=0)
    # The trainer stores a demo but its reply is lost: the retry with the same id gets its id.
    real_get, asked = client._get, []

    def reply_lost(key, *args):
        asked.append(key)
        reply = real_get(key, *args)
        if len(asked) == 1:
            raise ss.NoReply(key, 0.0, [])
        return reply

    monkeypatch.setattr(client, "_get", reply_lost)
    third = client.add_demo("once", d.x, frames=frames, dt=demos.dt)
    assert len(asked) == 2 and third == second + 1
    assert [x.id for x in client.demos("once").demos] == [first, second, third]


def test_bad_demos_are_refused_with_clear_errors(client, synth):
    demos = ss.load_demos(synth)
    d = demos.demos[0]
    frames = dict(zip(demos.frame_names, d.frames))
    with pytest.raises(ss.InvalidInput, match="x must have 2 dimensions"):
        client.add_demo("bad", d.x[:, 0], frames=frames, dt=0.01)
    nan = d.x.copy()
    nan[5, 1] = np.nan
    with pytest.raises(ss.InvalidInput, match="x holds NaN"):
        client.add_demo("bad", nan, frames=frames, dt=0.01)
    with pytest.raises(ss.InvalidInput, match="frame `goal` A must have 2 columns"):
        client.add_demo("bad", d.x, frames={"start": d.frames[0], "goal": (np.eye(3), [0, 0])}, dt=0.01)
    with pytest.raises(ss.InvalidInput, match="dx has 3 rows but x has 120"):
        client.add_demo("bad", d.x, dx=d.x[:3], frames=frames, dt=0.01)
    with pytest.raises(ss.InvalidInput, match="has no demos yet"):
        client.add_demo("bad", d.x, frames=d.frames)
    with pytest.raises(ss.InvalidInput, match="not a valid skill name"):
        client.add_demo("no/slash", d.x, frames=frames, dt=0.01)
    # What only the trainer can know: a demo unlike the skill's others, and checks at its edge.
    client.add_demo("bad", d.x, frames=frames, dt=0.01)
    with pytest.raises(ss.Conflict, match="2-D demos"):
        client.add_demo("bad", np.c_[d.x, d.x[:, :1]], frames=[(np.eye(3), np.zeros(3))] * 2)
    singular = {"start": (np.zeros((2, 2)), [0, 0]), "goal": d.frames[1]}
    with pytest.raises(ss.BadRequest) as e:
        client.add_demo("bad", d.x, frames=singular)
    assert "singular" in e.value.message or "invertible" in e.value.message, e.value.message
    # NaN that slipped past the client (a hand-made upload) is refused by the trainer too.
    upload = ss.wire.DemoUpload(0.01, demos.frame_names, ss.Demo(nan, d.frames).to_wire())
    with pytest.raises(ss.BadRequest) as e:
        client._ask(client.keys.demo_add("bad"), ss.wire.DemoAdded, upload)
    print("trainer on a NaN demo:", e.value.message)
    assert [x.id for x in client.demos("bad").demos] == [1]


def test_train_equals_offline_skill_train_and_versions_are_kept(client, synth, tmp_path, capfd):
    client.add_demos("fit", ss.load_demos(synth))
    model = client.train("fit", components=3)
    bar = capfd.readouterr().err
    assert "train fit" in bar and "it" in bar, f"no progress bar on stderr: {bar!r}"
    offline = tmp_path / "fit.model.json"
    skill("train", synth, "--components", 3, "-o", offline)
    ref = ss.Model.load(offline)
    assert (model.skill, model.version, model.components, model.dim) == ("fit", 1, 3, 2)
    assert model.mu.shape == (3, 2, 3) and model.sigma.shape == (3, 2, 3, 3)
    for name in ("priors", "mu", "sigma", "log_likelihood_history"):
        assert np.array_equal(getattr(model, name), getattr(ref, name)), name
    assert model.iterations == ref.iterations and model.log_likelihood == ref.log_likelihood
    # A model saved by the client reads back in `skill reproduce`'s format.
    model.save(tmp_path / "saved.model.json")
    assert ss.Model.load(tmp_path / "saved.model.json").priors.tolist() == model.priors.tolist()

    job = client.train("fit", components=4, kp=150.0, init="kmeans", seed=2, wait=False)
    assert isinstance(job, ss.Job)
    v2 = job.wait(progress=False)
    assert (v2.version, v2.components, v2.kp, v2.settings.init) == (2, 4, 150.0, ss.wire.InitKind.KMEANS)
    assert job.status().state == ss.JobState.DONE
    assert client.model("fit", version=1).components == 3
    assert client.model("fit").version == 2
    with pytest.raises(ss.NotFound, match="no model version 9"):
        client.model("fit", version=9)
    with pytest.raises(ss.NotFound, match="skill `never-trained` has no model$"):
        client.model("never-trained")
    with pytest.raises(ss.NotFound, match="no demonstrations"):
        client.train("never-trained", components=2, progress=False)
    with pytest.raises(ss.BadRequest, match="components"):
        client.train("fit", components=500, progress=False)
    # The trainer's check, word for word as `skill train` says it offline (clients/cli/tests/cli.rs).
    with pytest.raises(ss.BadRequest) as e:
        client.train("fit", components=2, min_iter=0, progress=False)
    assert str(e.value).endswith(
        "settings: min_iter must be at least 1 (EM compares each iteration with the one before), got 0"
    ), str(e.value)
    with pytest.raises(ss.BadRequest, match="max_iter must be at most 10000, got 20000"):
        client.train("fit", components=2, max_iter=20_000, progress=False)
    with pytest.raises(ss.InvalidInput, match="input must be one of"):
        client.train("fit", components=2, input="speed")


def test_training_for_variable_stiffness_equals_offline_skill_train(client, synth, tmp_path):
    client.add_demos("stiff", ss.load_demos(synth))
    model = client.train("stiff", components=3, stiffness="variable", kp_max=180.0, progress=False)
    assert model.settings.variable_stiffness == ss.wire.KpRange(50.0, 180.0)
    offline = tmp_path / "stiff.model.json"
    skill("train", synth, "--components", 3, "--stiffness", "variable", "--kp-max", 180, "-o", offline)
    ref = ss.Model.load(offline)
    for name in ("priors", "mu", "sigma", "log_likelihood_history"):
        assert np.array_equal(getattr(model, name), getattr(ref, name)), name
    # Learned for other gains than the constant model of the same demos.
    constant = client.train("stiff", components=3, progress=False)
    assert constant.settings.variable_stiffness is None
    assert not np.allclose(constant.mu, model.mu)
    with pytest.raises(ss.InvalidInput, match="kp_min/kp_max need"):
        client.train("stiff", components=3, kp_min=10.0)
    with pytest.raises(ss.InvalidInput, match="stiffness must be"):
        client.train("stiff", components=3, stiffness="soft")
    with pytest.raises(ss.InvalidInput, match="got kp_min = 300.0, kp_max = 200.0"):
        client.train("stiff", components=3, stiffness="variable", kp_min=300.0)


def test_a_running_job_can_be_cancelled_and_a_second_one_conflicts(client, synth):
    client.add_demos("long", ss.load_demos(synth))
    # min_iter keeps EM going for the most iterations a trainer allows (seconds) unless cancelled.
    job = client.train("long", components=12, tol=0.0, min_iter=9_998, max_iter=10_000, wait=False)
    with pytest.raises(ss.Conflict):
        client.train("long", components=3, wait=False)
    status = job.cancel()
    assert status.job == job.id
    with pytest.raises(ss.TrainingFailed, match="cancelled"):
        job.wait(progress=False, timeout=30)
    assert job.status().state == ss.JobState.CANCELLED


def product_of_gaussians(model: ss.Model, frames):
    """Eq. (3) written out in the test, to check the trainer's world-frame components."""
    u = model.input_dim
    mus, sigmas = [], []
    for i in range(model.components):
        lam_sum, eta_sum = 0, 0
        for j, (A, b) in enumerate(frames):
            Af = np.eye(model.mu.shape[2])
            Af[u:, u:] = A
            bf = np.r_[np.zeros(u), b]
            mu = Af @ model.mu[i, j] + bf
            lam = np.linalg.inv(Af @ model.sigma[i, j] @ Af.T)
            lam_sum, eta_sum = lam_sum + lam, eta_sum + lam @ mu
        s = np.linalg.inv(lam_sum)
        mus.append(s @ eta_sum)
        sigmas.append(s)
    return np.array(mus), np.array(sigmas)


def test_reproduce_equals_skill_reproduce(client, synth, tmp_path):
    client.add_demos("plan", ss.load_demos(synth))
    model = client.train("plan", components=3, progress=False)
    theta = 0.6
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    frames = [(np.eye(2), np.array([0.05, -0.1])), (rot, np.array([0.7, 0.45]))]
    x0 = [0.05, -0.1]
    plan = client.reproduce("plan", frames, x0, samples=2, seed=4, stiffness="variable")
    n, d = model.steps, 2
    assert plan.x.shape == (n, d) and plan.attractor_cov.shape == (n, d, d)
    assert plan.relevance.shape == (n, 2) and plan.activations.shape == (n, 3)
    assert plan.sample_x.shape == (2, n, d) and plan.stiffness.shape == (n, d, d)
    assert np.allclose(plan.relevance.sum(axis=1), 1.0)

    model.save(tmp_path / "m.model.json")
    ss.save_frames(tmp_path / "s.frames.json", frames)
    skill("reproduce", tmp_path / "m.model.json", "--frames", tmp_path / "s.frames.json", "--x0=0.05,-0.1",
          "--samples", 2, "--seed", 4, "--stiffness", "variable", "-o", tmp_path / "r.repro.json")  # fmt: skip
    ref = ss.Reproduction.load(tmp_path / "r.repro.json")
    for name in ("t", "input", "attractor", "attractor_cov", "x", "dx", "ddx", "relevance", "activations", "stiffness", "sample_x", "sample_attractor"):
        assert np.array_equal(getattr(plan, name), getattr(ref, name)), name
    # Given time to settle (the demos last 1.2 s), the motion ends at the new goal.
    settled = client.reproduce("plan", frames, x0, steps=250)
    gap = np.linalg.norm(settled.x[-1] - frames[1][1])
    print(f"reproduce: ends {gap * 1000:.2f} mm from the new goal")
    assert gap < 0.02

    mu, sigma = product_of_gaussians(model, frames)
    assert np.allclose(plan.world_mu, mu, atol=1e-9) and np.allclose(plan.world_sigma, sigma, atol=1e-9)

    # Frames by name, a moving goal, an older version, the paper's covariance.
    moving = (np.broadcast_to(rot, (n, 2, 2)), np.linspace([0.7, 0.45], [0.8, 0.3], n))
    by_name = client.reproduce("plan", {"goal": moving, "start": frames[0]}, x0, covariance="paper", version=1)
    assert by_name.attractor_cov.shape == (n, d, d)
    assert np.linalg.norm(by_name.attractor[-1] - [0.8, 0.3]) < 0.02

    with pytest.raises(ss.BadRequest, match="frames"):
        client.reproduce("plan", frames[:1], x0)
    # A 3-D situation for a 2-D model.
    with pytest.raises(ss.BadRequest, match="3 numbers but 2 were expected"):
        client.reproduce("plan", [(np.eye(3), np.zeros(3))] * 2, [0, 0, 0])
    with pytest.raises(ss.InvalidInput, match=r"x0 must have 2 numbers \(the model's dimension D\), got 3"):
        client.reproduce("plan", frames, [0, 0, 0])
    with pytest.raises(ss.InvalidInput, match="x0 holds NaN"):
        client.reproduce("plan", frames, [np.nan, 0])
    with pytest.raises(ss.InvalidInput, match="the model's frames are start, goal; missing start"):
        client.reproduce("plan", {"goal": frames[1]}, x0)
    with pytest.raises(ss.BadRequest, match="singular|invertible"):
        client.reproduce("plan", [frames[0], (np.zeros((2, 2)), [1, 1])], x0)
    with pytest.raises(ss.NotFound):
        client.reproduce("no-such-skill", frames, x0)
    with pytest.raises(ss.TooLarge, match="max_reproduce_bytes"):
        client.reproduce("plan", frames, x0, steps=1_000_000, samples=100)


def test_service_not_running_gives_a_clear_error_within_the_timeout(trainer):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    begun = time.monotonic()
    with pytest.raises(ss.ConnectionFailed, match=f"nothing answered at {endpoint} within 1.5 s"):
        ss.Client(endpoint, timeout=1.5)
    assert time.monotonic() - begun < 1.5 + 5.0
    # Linked to the trainer, but no robot answers.
    with ss.Client(trainer.endpoint, timeout=1.5) as c:
        for call in (lambda: c.reproducer("arm").status(), lambda: c.push("arm", [0, 0, 1], 0.1)):
            begun = time.monotonic()
            with pytest.raises(ss.NoReply, match=f"no reply on .* within 1.5 s: is the service running and reachable at {trainer.endpoint}"):
                call()
            # Bounded by the timeout (plus slack for a loaded machine), not hanging.
            assert time.monotonic() - begun < 1.5 + 5.0
    with pytest.raises(ss.InvalidInput, match="timeout"):
        ss.Client(endpoint, timeout=0)


def test_publish_frame_stamps_its_capture_time():
    """No service needed: the client's own session hears its publications."""
    from skillspring import wire

    with ss.Client(None, timeout=1.0) as c:
        heard = []
        key = c.keys.frame("reach", "goal")
        sub = c.session.declare_subscriber(key, lambda s: heard.append((str(s.encoding), s.payload.to_bytes())))
        try:
            before = time.time_ns()
            c.publish_frame("reach", "goal", b=[0.5, 0.25])
            after = time.time_ns()
            sensor = 1_796_000_000_123_456_789
            c.publish_frame("reach", "goal", A=[[0, -1], [1, 0]], b=[0.5, 0.25], captured_ns=sensor)
            c.publish_frame("reach", "goal", position=[0, 0, 0], quaternion=[0, 0, 0, 1], captured_ns=np.uint64(7))
            wait_until(lambda: len(heard) == 3, 5, "the client did not hear its three poses")
        finally:
            sub.undeclare()
        poses = [wire.decode(wire.FramePose, e, p) for e, p in heard]
        assert before <= poses[0].captured_ns <= after
        assert np.array_equal(poses[0].a, np.eye(2).reshape(-1)) and np.array_equal(poses[0].b, [0.5, 0.25])
        # The golden pose, byte for byte (proto/golden/FramePose.bin).
        from conftest import GOLDEN

        assert heard[1] == (wire.FramePose.encoding(), (GOLDEN / "FramePose.bin").read_bytes())
        assert poses[2].captured_ns == 7 and type(poses[2].captured_ns) is int
        for bad, why in [(1.7e18, "integer of UNIX nanoseconds"), (-5, "between 1 and 2\\*\\*64-1"),
                         (0, "between 1"), (1 << 64, "between 1"), (True, "integer"), ("now", "integer")]:  # fmt: skip
            with pytest.raises(ss.InvalidInput, match=why):
                c.publish_frame("reach", "goal", b=[0, 0], captured_ns=bad)


def test_a_zenoh_config_file_is_used(trainer, tmp_path):
    config = tmp_path / "peer.json5"
    config.write_text(
        '{ mode: "peer", connect: { endpoints: ["%s"] }, listen: { endpoints: [] },'
        " scouting: { multicast: { enabled: false } } }" % trainer.endpoint
    )
    with ss.Client(zenoh_config=config, timeout=5) as c:
        with pytest.raises(ss.NotFound, match="no skill `absent`"):
            c.demos("absent")
    with pytest.raises(ss.InvalidInput, match="missing.json5"):
        ss.Client(zenoh_config=tmp_path / "missing.json5")
    with pytest.raises(ss.InvalidInput, match="bad zenoh endpoint"):
        ss.Client("localhost:7447")
    # A client-mode session needs its router at once.
    router = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(ss.ConnectionFailed, match=router):
        ss.Client(router, mode="client")


def test_the_key_prefix_separates_deployments(tmp_path):
    """A trainer under `lab/cell2` answers a client with that prefix, and only that one."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    svc = Service("skillspring-trainer", ["--listen", endpoint, "--data-dir", str(tmp_path / "d"), "--prefix", "lab/cell2"],
                  tmp_path / "t.log")  # fmt: skip
    try:
        with ss.Client(endpoint, prefix="lab/cell2", timeout=20.0) as lab:  # waits for the trainer's port

            def answered():
                try:
                    lab.demos("reach")
                except ss.NotFound as e:
                    return e.key == "lab/cell2/demos/reach/list"

            wait_until(answered, 20, "the lab/cell2 trainer did not answer")
        with ss.Client(endpoint, timeout=1.0) as default:
            with pytest.raises(ss.NoReply, match="skill/demos/reach/list"):
                default.demos("reach")
        with pytest.raises(ss.InvalidInput, match="prefix"):
            ss.Client(endpoint, prefix="lab/*")
    finally:
        assert svc.stop() == 0


def test_task_variable_input_goes_through_demos_training_and_plans(client, synth, tmp_path):
    """A task-input skill: every demo carries u (N, U) and plans take u per step, as in
    `skill reproduce` with a frames file's `input`."""
    demos = ss.load_demos(synth)
    for d in demos.demos:
        n = d.x.shape[0]
        # The task variable: a progress signal the robot would read from the world.
        u = np.linspace(0.0, 1.0, n)[:, None]
        client.add_demo("task", d.x, frames=dict(zip(demos.frame_names, d.frames)), input=u, dt=demos.dt)
    back = client.demo("task", 1)
    assert back.input.shape == (120, 1)
    model = client.train("task", components=3, input="task", progress=False)
    assert (model.input_kind, model.input_dim) == (ss.wire.InputKind.TASK, 1)
    frames = [(np.eye(2), np.array([0.0, 0.0])), (np.eye(2), np.array([0.7, 0.3]))]
    u = np.linspace(0.0, 1.0, 150)[:, None]
    plan = client.reproduce("task", frames, [0.0, 0.0], input=u, steps=150)
    assert np.array_equal(plan.input, u)
    model.save(tmp_path / "task.model.json")
    ss.save_frames(tmp_path / "task.frames.json", frames, input=u)
    skill("reproduce", tmp_path / "task.model.json", "--frames", tmp_path / "task.frames.json", "--x0=0,0",
          "--steps", 150, "-o", tmp_path / "task.repro.json")  # fmt: skip
    ref = ss.Reproduction.load(tmp_path / "task.repro.json")
    assert np.array_equal(plan.x, ref.x) and np.array_equal(plan.attractor, ref.attractor)
    with pytest.raises(ss.BadRequest, match="input"):
        client.reproduce("task", frames, [0.0, 0.0], steps=150)
    with pytest.raises(ss.BadRequest, match="input has 7 rows"):
        client.reproduce("task", frames, [0.0, 0.0], input=np.zeros((7, 1)), steps=150)
    client.add_demos("time-driven", demos)
    client.train("time-driven", components=3, progress=False)
    with pytest.raises(ss.BadRequest, match="only for task-variable models"):
        client.reproduce("time-driven", frames, [0.0, 0.0], input=u)


def test_a_deleted_demo_comes_back_from_the_trash_and_the_delete_is_logged(trainer, client, synth):
    demos = ss.load_demos(synth)
    ids = client.add_demos("trash", demos)
    client.delete_demo("trash", ids[0])
    assert [d.id for d in client.demos("trash").demos] == ids[1:]
    log = trainer.processes["trainer"].log_text()
    zid = str(client.session.info.zid())
    assert any("demo deleted" in line and f"requester={zid}" in line for line in log.splitlines()), log
    back = client.restore_demo("trash", ids[0])
    assert (back.id, back.samples) == (ids[0], len(demos.demos[0].x))
    assert np.array_equal(client.demo("trash", ids[0]).x, demos.demos[0].x)
    assert [d.id for d in client.demos("trash").demos] == ids
    with pytest.raises(ss.NotFound, match="never deleted"):
        client.restore_demo("trash", 99)


def test_four_demos_with_four_components_warn_and_em_at_the_cap_says_not_converged(client, synth, capfd):
    client.add_demos("poor", ss.load_demos(synth))
    capfd.readouterr()
    with pytest.warns(UserWarning) as caught:
        model = client.train("poor", components=4, min_iter=5, max_iter=10)
    said = [str(w.message) for w in caught]
    bar = capfd.readouterr().err
    print(bar, *said, sep="\n")
    job = [s for s in client.jobs("poor") if s.model_version == model.version][0]
    assert (job.iteration, job.converged) == (9, False), job  # the premise: EM ran to the cap
    assert any("4 demos for K = 4 components, fewer than 2 per component" in w for w in said), said
    assert any(w.startswith("warning: EM did not converge") for w in said), said
    assert job.warnings == said
    assert "not converged (EM stopped at max_iter)" in bar, bar
    # Job.wait keeps the verdict; K = 2 converges, with no warning.
    waited = client.train("poor", components=2, wait=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        waited.wait(progress=False)
    assert (waited.converged, waited.warnings) == (True, [])


def test_a_job_killed_with_the_trainer_fails_and_job_wait_says_so(synth, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--listen", endpoint, "--data-dir", str(tmp_path / "data")]
    trainer = Service("skillspring-trainer", args, tmp_path / "before.log")
    try:
        with ss.Client(endpoint, timeout=10.0) as c:
            wait_until(lambda: c.jobs("long") is not None, 10.0, "the trainer answers")
            c.add_demos("long", ss.load_demos(synth))
            job = c.train("long", components=40, min_iter=9_998, max_iter=10_000, wait=False)
            wait_until(lambda: job.status().iteration >= 5, 10.0, "the job runs")
            trainer.kill()
            killed = time.monotonic()
            trainer = Service("skillspring-trainer", args, tmp_path / "after.log")
            with pytest.raises(ss.TrainingFailed, match="ended failed: the trainer restarted$"):
                job.wait(progress=False, timeout=60.0)
            print(f"Job.wait reported the restart {time.monotonic() - killed:.2f} s after the kill")
            later = c.train("long", components=2, wait=False)
            assert later.id > job.id, (later.id, job.id)
    finally:
        trainer.stop()
