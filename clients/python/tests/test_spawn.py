"""``skillspring.spawn`` starts the trainer, a robot (joint-sim) and a reproducer on loopback,
each answering, and stops them all; a start that fails leaves no process behind, and one that
ignores SIGINT is killed. ``plant="mujoco"`` starts skillspring-mujoco as the joint side, its
own flags passed through."""

from __future__ import annotations

import os
import time

import pytest
from conftest import BIN, binary, need_mujoco

import skillspring as ss


def alive(pid: int) -> bool:
    """The process runs (a zombie, exited but not reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_spawn_starts_a_trainer_a_robot_and_a_reproducer_that_answer_and_stops_them_all(tmp_path):
    binary("skillspring-reproducer")
    begun = time.monotonic()
    with ss.spawn(robot="spawned", skills=["reach"], start=[0.1, 0.0, 0.2], bin_dir=BIN) as services:
        print(f"spawn: three services up in {time.monotonic() - begun:.2f} s")
        assert sorted(services.processes) == ["joint-sim-spawned", "reproducer-spawned-0", "trainer"]
        pids = [p.proc.pid for p in services.processes.values()]
        assert all(alive(pid) for pid in pids)
        work = services.work
        with services.client(timeout=5) as c:
            with pytest.raises(ss.NotFound):  # the trainer answers: no demos of this skill
                c.demos("reach")
            status = c.reproducer("spawned").status()
            assert (status.robot, status.skill, status.state) == ("spawned", "reach", ss.ReproducerState.Idle)
            c.push("spawned", [0.0, 0.0, 1.0], 0.01)  # joint-sim takes it (a refusal would raise)
            with pytest.raises(ss.BadRequest, match="effector"):
                c.push("spawned", [0.0, 0.0, 1.0], 0.01, effector=1)  # it has one hand
    assert not any(alive(pid) for pid in pids), [p for p in services.processes.values()]
    assert {p.proc.returncode for p in services.processes.values()} == {0}
    assert not work.exists(), "the work directory spawn made is removed after a clean stop"


def test_a_failed_start_stops_what_was_started_and_a_process_deaf_to_sigint_is_killed(tmp_path):
    """A reproducer that never answers (it ignores SIGINT and sleeps): spawn raises
    SpawnFailed after its timeout, and the trainer and joint-sim it started are gone too."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("skillspring-trainer", "skillspring-joint-sim"):
        os.symlink(binary(name), bin_dir / name)
    deaf = bin_dir / "skillspring-reproducer"
    deaf.write_text("#!/bin/sh\necho deaf reproducer: $@\ntrap '' INT\nexec sleep 60\n")
    deaf.chmod(0o755)
    work = tmp_path / "work"
    begun = time.monotonic()
    with pytest.raises(ss.SpawnFailed, match="reproducer-deaf-0: the reproducer of `deaf`.*did not answer") as failed:
        ss.spawn(robot="deaf", skills=["reach"], bin_dir=bin_dir, work=work, timeout=2, stop_timeout=0.5)
    print(f"spawn failed after {time.monotonic() - begun:.2f} s: {failed.value}")
    assert "deaf reproducer: --robot deaf" in str(failed.value)  # the log's end is in the message
    services = failed.value.services
    assert sorted(services.processes) == ["joint-sim-deaf", "reproducer-deaf-0", "trainer"]
    assert not any(alive(p.proc.pid) for p in services.processes.values())
    codes = {name: p.proc.returncode for name, p in services.processes.items()}
    assert codes == {"trainer": 0, "joint-sim-deaf": 0, "reproducer-deaf-0": -9}, codes
    assert (work / "reproducer-deaf-0.log").exists(), "a failed group keeps its logs"


def test_missing_binaries_are_named(tmp_path):
    with pytest.raises(ss.SpawnFailed, match=f"skillspring-trainer not found in {tmp_path}"):
        ss.spawn(bin_dir=tmp_path)
    with pytest.raises(ss.InvalidInput, match="need a robot"):
        ss.spawn(skills=["reach"], bin_dir=BIN)


def test_a_group_under_another_key_prefix_answers_under_it_only():
    with ss.spawn(robot="prefixed", skills=["reach"], bin_dir=BIN, prefix="lab/cell9") as services:
        with services.client(timeout=2) as lab:
            assert lab.keys.prefix == "lab/cell9"
            assert lab.reproducer("prefixed").status().skill == "reach"
        with ss.Client(services.endpoint, timeout=1) as default:
            with pytest.raises(ss.NoReply, match="skill/"):
                default.reproducer("prefixed").status()


def test_the_joint_side_can_be_another_plant_its_flags_passed_through(tmp_path):
    """plant="mujoco" starts the binary skillspring-mujoco (here a stand-in: joint-sim under
    that name, which says how it was started), named after its plant, robot_args after the
    common flags; it is waited for by a push like joint-sim, and drives the reproducers."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("skillspring-trainer", "skillspring-reproducer"):
        os.symlink(binary(name), bin_dir / name)
    stand_in = bin_dir / "skillspring-mujoco"
    stand_in.write_text(f"#!/bin/sh\necho mujoco stand-in: \"$@\"\nexec {binary('skillspring-joint-sim')} \"$@\"\n")
    stand_in.chmod(0o755)
    with ss.spawn(robot="mj", skills=["reach", "wave"], start=[[0.4, -0.2, 0.3], [0.4, 0.2, 0.3]], bin_dir=bin_dir,
                  plant="mujoco", robot_args=["--pose-rate", "50"]) as services:  # fmt: skip
        assert sorted(services.processes) == ["mujoco-mj", "reproducer-mj-0", "reproducer-mj-1", "trainer"]
        started = services.processes["mujoco-mj"].log_text().splitlines()[0]
        assert started.startswith("mujoco stand-in: --robot mj --iox-prefix "), started
        assert started.endswith(" --effectors 2 --start 0.4,-0.2,0.3 --start 0.4,0.2,0.3 --pose-rate 50"), started
        with services.client(timeout=5) as c:
            statuses = sorted((s.effector, s.skill) for s in c.reproducer("mj").statuses(timeout=1))
            assert statuses == [(0, "reach"), (1, "wave")], statuses
            c.push("mj", [0.0, 0.0, 1.0], 0.01, effector=1)
    assert {p.proc.returncode for p in services.processes.values()} == {0}


def test_an_unknown_plant_is_refused_before_anything_starts(tmp_path):
    with pytest.raises(ss.InvalidInput, match="plant must be one of joint-sim, mujoco, got `gazebo`"):
        ss.spawn(robot="r", skills=["reach"], bin_dir=BIN, plant="gazebo", work=tmp_path / "w")
    assert not (tmp_path / "w").exists(), "nothing was started, not even the trainer"
    with ss.Services(bin_dir=BIN, work=tmp_path / "group") as services:
        services.start_trainer()
        with pytest.raises(ss.InvalidInput, match="got `joint_sim`"):
            services.start_robot("r", plant="joint_sim")
        assert sorted(services.processes) == ["trainer"]


def test_spawn_starts_the_mujoco_arms_and_they_take_pushes():
    need_mujoco()
    binary("skillspring-reproducer")
    begun = time.monotonic()
    with ss.spawn(robot="mjreal", skills=["reach", "wave"], bin_dir=BIN, plant="mujoco") as services:
        print(f"spawn: trainer, MuJoCo arms and two reproducers up in {time.monotonic() - begun:.2f} s")
        assert sorted(services.processes) == ["mujoco-mjreal", "reproducer-mjreal-0", "reproducer-mjreal-1", "trainer"]
        with services.client(timeout=5) as c:
            c.push("mjreal", [0.0, 0.0, 1.0], 0.01, effector=1)
            with pytest.raises(ss.BadRequest, match="effector"):
                c.push("mjreal", [0.0, 0.0, 1.0], 0.01, effector=2)  # two arms
    assert {p.proc.returncode for p in services.processes.values()} == {0}
