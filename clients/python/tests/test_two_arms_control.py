"""A two-armed robot: one skillspring-joint-sim with two effectors and two reproducers, one per
arm (``--effector 0`` and ``--effector 1``, each following its own skill), both answering the
robot's control key. The robot-wide commands (Start, Stop, Reset, SetTimeScale) must reach both
reproducers and read both replies: a Stop that reached one arm only would leave the other one
moving. Each command's query is recorded (a spy on the client's session) to tell that apart from
the old single query (zenoh's default target and consolidation: one reply read, and whether the
other arm got it at all left to zenoh's choice of target).

On loopback only (the services' and the client's multicast scouting is off), with an iceoryx2
prefix of this test's own; every wait is bounded."""

from __future__ import annotations

import subprocess
import time

import pytest
import zenoh
from conftest import BIN, wait_until

import skillspring as ss
from skillspring import ReproducerState, wire
from skillspring.spawn import REPRODUCER

ROBOT = "twoarms"
SKILLS = ("twoarmsleft", "twoarmsright")  # effector 0, effector 1


def train(client: ss.Client, skill: str, seed: int, dir) -> None:
    """A tiny 3-D reach model of ``skill`` on the trainer (frames ``start`` and ``goal``)."""
    demos = dir / f"{skill}.demos.json"
    subprocess.run([str(BIN / "skill"), "synth", "--dim", "3", "--demos", "3", "--no-distractor", "--seed", str(seed),
                    "-o", str(demos)], check=True, capture_output=True, timeout=60)  # fmt: skip
    client.add_demos(skill, ss.load_demos(demos))
    client.train(skill, components=2, max_iter=20, progress=False, wait_timeout=120)


def by_skill(statuses: list[wire.ReproducerStatus]) -> dict[str, wire.ReproducerStatus]:
    assert len(statuses) == 2, f"{len(statuses)} reproducers answered, not 2: {statuses}"
    out = {s.skill: s for s in statuses}
    assert sorted(out) == sorted(SKILLS), f"the reproducers follow {sorted(out)}, not {sorted(SKILLS)}"
    return out


def states(control: ss.ReproducerControl) -> dict[str, ReproducerState]:
    return {skill: s.state for skill, s in by_skill(control.statuses()).items()}


class QuerySpy:
    """The client's zenoh session, recording each control query: its command, target,
    consolidation and how many replies it got."""

    def __init__(self, session):
        self.session, self.queries = session, []

    def __getattr__(self, name):
        return getattr(self.session, name)

    def get(self, selector, **kwargs):
        replies = list(self.session.get(selector, **kwargs))
        command = None
        if "payload" in kwargs:
            command = wire.decode(wire.ReproducerControl, str(kwargs["encoding"]), kwargs["payload"]).command
        self.queries.append((command, kwargs.get("target"), kwargs.get("consolidation"), len(replies)))
        return iter(replies)

    def last(self, command):
        """The last query of ``command``, as (target, consolidation, replies)."""
        found = [q[1:] for q in self.queries if q[0] == command]
        assert found, f"no {command.name} query was sent: {self.queries}"
        return found[-1]


TO_EVERY_ONE = (zenoh.QueryTarget.ALL, zenoh.ConsolidationMode.NONE, 2)


def test_stop_start_reset_and_time_scale_reach_both_arms(trainer, tmp_path):
    with ss.Client(trainer.endpoint, timeout=10) as c:
        for seed, skill in enumerate(SKILLS, start=21):
            train(c, skill, seed, tmp_path)

    # One joint-sim with two effectors and a reproducer per arm, joining the trainer.
    services = ss.Services(connect=trainer.endpoint, bin_dir=BIN, work=tmp_path)
    try:
        services.start_robot(ROBOT, "--pose-rate", "0", effectors=2, start=[[0.02, -0.03, 0.01], [0.3, 0.2, 0.1]])
        for effector, skill in enumerate(SKILLS):
            services.start_reproducer(ROBOT, skill, effector=effector)

        with ss.Client(trainer.endpoint, timeout=5) as c:
            control = c.reproducer(ROBOT)

            def both_ready():
                s = control.statuses(timeout=2)
                return len(s) == 2 and all(x.model_version > 0 and x.state == ReproducerState.Ready for x in s)

            wait_until(both_ready, 30, "both reproducers did not answer Ready with their model")

            c.session = spy = QuerySpy(c.session)
            Command = wire.ControlCommand

            # Stop reaches both: each one's status changed (Ready to Stopped), not just the one
            # whose reply stop() returns, and both replies were waited for.
            stopped = control.stop()
            assert stopped.state == ReproducerState.Stopped, stopped
            assert spy.last(Command.STOP) == TO_EVERY_ONE
            now = by_skill(control.statuses())
            assert all(s.state == ReproducerState.Stopped and not s.running for s in now.values()), now

            # Start reaches both: they leave Stopped (no frame is streamed: both wait for theirs).
            started = control.start()
            assert started.state == ReproducerState.WaitingForFrames, started
            assert spy.last(Command.START) == TO_EVERY_ONE
            now = by_skill(control.statuses())
            assert all(s.running and s.state == ReproducerState.WaitingForFrames for s in now.values()), now

            # Stop and Start once more.
            control.stop()
            assert all(s == ReproducerState.Stopped for s in states(control).values())
            control.start()
            assert all(s == ReproducerState.WaitingForFrames for s in states(control).values())

            # SetTimeScale reaches both arms (they keep one pace), Reset stops both at t = 0.
            assert control.set_time_scale(0.5).time_scale == 0.5
            assert spy.last(Command.SET_TIME_SCALE) == TO_EVERY_ONE
            assert all(s.time_scale == 0.5 for s in by_skill(control.statuses()).values())
            assert control.reset().state == ReproducerState.Stopped
            assert spy.last(Command.RESET) == TO_EVERY_ONE
            now = by_skill(control.statuses())
            assert all(s.state == ReproducerState.Stopped and s.t == 0.0 for s in now.values()), now
            assert spy.last(Command.STATUS) == TO_EVERY_ONE  # statuses() shares the path

            # A refusal is raised once both have answered (each refuses this scale).
            with pytest.raises(ss.BadRequest, match="time_scale"):
                control.set_time_scale(200.0)
            assert spy.last(Command.SET_TIME_SCALE) == TO_EVERY_ONE
            assert all(s.time_scale == 0.5 for s in by_skill(control.statuses()).values())

            # Status reads every reply too (a queryable declared complete cannot answer for the
            # robot), and returns the lowest effector's; effector= names one arm.
            assert control.status().skill == SKILLS[0]
            assert spy.last(Command.STATUS) == TO_EVERY_ONE
            assert control.status(effector=1).effector == 1
            assert control.effectors() == [0, 1]

            # SelectSkill switches one arm: effector 1 follows the left arm's skill, effector 0
            # keeps its own. A request naming one effector is answered by that arm only.
            switched = control.select_skill(SKILLS[0], effector=1)
            assert (switched.effector, switched.skill) == (1, SKILLS[0]), switched
            assert spy.last(Command.SELECT_SKILL)[2] == 1
            now = {s.effector: s.skill for s in control.statuses()}
            assert now == {0: SKILLS[0], 1: SKILLS[0]}, now
            control.select_skill(SKILLS[1], effector=1)
            assert {s.effector: s.skill for s in control.statuses()} == {0: SKILLS[0], 1: SKILLS[1]}
            with pytest.raises(ss.InvalidInput, match="no reproducer for effector 2"):
                control.stop(effector=2)

            # Telemetry: both arms publish on the robot's key, each naming its skill and
            # effector; effector= keeps one arm's only.
            with c.telemetry(ROBOT) as every, c.telemetry(ROBOT, effector=1) as left:
                seen = {(t.skill, t.effector) for t in every.take(100, timeout=5)}
                assert seen == {(skill, e) for e, skill in enumerate(SKILLS)}, seen
                assert {(t.skill, t.effector) for t in left.take(30, timeout=5)} == {(SKILLS[1], 1)}
            # Loop statistics too, every second from each arm.
            with c.loop_stats(ROBOT) as every, c.loop_stats(ROBOT, effector=0) as right:
                assert {s.effector for s in every.take(6, timeout=5)} == {0, 1}
                assert {s.effector for s in right.take(2, timeout=5)} == {0}

            # Nobody on a robot's key: NoReply, within the timeout.
            begun = time.monotonic()
            with pytest.raises(ss.NoReply, match="reproducer/nobody"):
                c.reproducer("nobody").stop(timeout=1)
            assert time.monotonic() - begun < 1 + 5
    finally:
        codes = services.stop()
    logs = "\n".join(f"--- {name} ---\n{p.log_text(1500)}" for name, p in services.processes.items())
    assert set(codes.values()) == {0} and len(codes) == 3, f"exit codes {codes}\n{logs}"


def test_stop_all_stops_every_robot_of_the_site(trainer, tmp_path):
    with ss.Client(trainer.endpoint, timeout=10) as c:
        train(c, SKILLS[0], 31, tmp_path)
    robots = ("stopall1", "stopall2")
    services = ss.Services(connect=trainer.endpoint, bin_dir=BIN, work=tmp_path)
    try:
        for robot in robots:
            services.start_robot(robot, "--pose-rate", "0")
            services.start_reproducer(robot, SKILLS[0], "--autostart")
        with ss.Client(trainer.endpoint, timeout=5) as c:
            # Both autostarted on the model: not holding as a Stop asks. `running` is the latched
            # Start, set as the model is handed over; the loop takes the model a tick later, and a
            # Stop before that answers Idle. So wait for the loop's state, not the latch.
            def started(robot):
                st = c.reproducer(robot).status(timeout=2)
                return st.running and st.state not in (ReproducerState.Idle, ReproducerState.Ready)

            for robot in robots:
                wait_until(lambda r=robot: started(r), 30, f"{robot} did not start")
            before = {r: c.reproducer(r).status().state for r in robots}
            stopped = c.stop_all()
            print(f"stop_all: before {before}, after {({r: [s.state.name for s in st] for r, st in stopped.items()})}")
            assert set(robots) <= set(stopped), stopped
            for robot in robots:
                st = c.reproducer(robot).status()
                assert st.state == ReproducerState.Stopped and not st.running, st

            # The same from the command line, after a Start of each.
            for robot in robots:
                assert c.reproducer(robot).start().running
            out = subprocess.run([str(BIN / "skill"), "robot", "stop", "--all", "--connect", trainer.endpoint],
                                 capture_output=True, text=True, timeout=60)  # fmt: skip
            print(f"skill robot stop --all: exit {out.returncode}:\n{out.stdout}{out.stderr}")
            assert out.returncode == 0, out
            for robot in robots:
                assert f"{robot}/0 {SKILLS[0]}: Stopped" in out.stdout, out.stdout
                assert c.reproducer(robot).status().state == ReproducerState.Stopped
    finally:
        codes = services.stop()
    logs = "\n".join(f"--- {name} ---\n{p.log_text(1500)}" for name, p in services.processes.items())
    assert set(codes.values()) == {0} and len(codes) == 4, f"exit codes {codes}\n{logs}"


def test_two_reproducers_for_one_effector_are_reported_as_a_misconfiguration(trainer, tmp_path):
    """Two hosts that both claim robot ``twin``'s effector 0 (two joint sides, each with its
    reproducer): every client says so instead of reading one of them."""
    with ss.Client(trainer.endpoint, timeout=10) as c:
        train(c, SKILLS[0], 41, tmp_path)
    robot = "twin"
    first = ss.Services(connect=trainer.endpoint, bin_dir=BIN, work=tmp_path / "a")
    second = ss.Services(connect=trainer.endpoint, bin_dir=BIN, work=tmp_path / "b")
    try:
        first.start_robot(robot, "--pose-rate", "0")
        first.start_reproducer(robot, SKILLS[0])
        second.start_robot(robot, "--pose-rate", "0")
        # Not start_reproducer: it waits for a clean status, which this robot no longer gives.
        flags = second._member(robot) + ["--skill", SKILLS[0], "--effector", "0"]
        second._start("reproducer-twin-0", REPRODUCER, flags)
        with ss.Client(trainer.endpoint, timeout=5) as c:

            def misconfigured():
                try:
                    c.reproducer(robot).statuses(timeout=2)
                except ss.RobotNotHeld as e:
                    return "two reproducers answer for effector 0" in str(e)
                return False

            wait_until(misconfigured, 30, "two reproducers for effector 0 were not reported")
        out = subprocess.run([str(BIN / "skill"), "robot", "status", "--robot", robot, "--connect", trainer.endpoint],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        print(f"skill robot status: exit {out.returncode}: {out.stderr.strip()}")
        assert out.returncode == 2 and "two reproducers answer for effector 0" in out.stderr, out
    finally:
        codes = {**first.stop(), **{f"b-{k}": v for k, v in second.stop().items()}}
    assert set(codes.values()) == {0}, codes
