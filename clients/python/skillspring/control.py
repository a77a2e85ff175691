"""Control of a robot's reproducers (one per effector): every request to each reproducer it
addresses, counted by their liveliness tokens, every reply read (``proto/WIRE.md``,
"Controlling a robot"; the Rust side's ``proto/src/control.rs``)."""

from __future__ import annotations

import math
import operator
import time
from typing import TYPE_CHECKING

from . import wire
from .errors import InvalidInput, NoReply, RobotNotHeld, SkillspringError
from .keys import check_name

if TYPE_CHECKING:
    from .client import Client


class ReproducerControl:
    """Control of one robot's reproducers; every call returns the
    :class:`~skillspring.wire.ReproducerStatus` after the change. Its ``state`` is a
    :class:`~skillspring.ReproducerState` (``status().state.name == "WaitingForFrames"``):
    whether the command drives the robot (``Running``, ``Done``) or holds it, and why.

    A robot may have several reproducers, one per effector (``--effector``: both arms of a
    two-armed robot), all answering on its control key; each declares a liveliness token
    (``alive/reproducer/<robot>/<effector>``), so the client knows how many replies to wait
    for. Every request goes to every reproducer it addresses (``effector=None``: all of them,
    or one effector's) and every reply is read: a queryable that claims to be complete cannot
    swallow it. :meth:`statuses` lists each one's status; the other calls return the status
    of the lowest effector addressed. Two replies for one effector raise
    :class:`~skillspring.errors.RobotNotHeld` (a misconfiguration), as does a Stop that a
    reproducer answers in a driving state. A query sent before a reproducer's declaration
    reached this session is asked again within ``timeout``."""

    def __init__(self, client: Client, robot: str):
        self.client, self.robot = client, check_name("robot", robot)

    def effectors(self, timeout: float | None = None) -> list[int]:
        """The effectors driven by the robot's reproducers, from their liveliness tokens;
        NoReply when none is seen within ``timeout``."""
        timeout = self.client.timeout if timeout is None else float(timeout)
        found = _reproducer_tokens(self.client, self.client.keys.alive_reproducers(self.robot), timeout)
        if self.robot not in found:
            raise NoReply(self.client.keys.alive_reproducers(self.robot), timeout, self.client.endpoints)
        return sorted(found[self.robot])

    def _control(
        self, command, time_scale: float = 1.0, skill: str = "", effector: int | None = None, timeout=None
    ) -> list[wire.ReproducerStatus]:
        """``command`` to the addressed reproducers: each one's status, by effector (see the
        class doc). A refusal is raised once every reply is in."""
        timeout = self.client.timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + timeout
        key = self.client.keys.reproducer_control(self.robot)
        present = self.effectors(timeout)
        if effector is not None:
            effector = operator.index(effector)
            if effector not in present:
                raise InvalidInput(f"robot `{self.robot}` has no reproducer for effector {effector} (it has {present})")
        expected = set(present) if effector is None else {effector}
        requester = str(self.client.session.zid())
        statuses: dict[int, wire.ReproducerStatus] = {}
        error: SkillspringError | None = None
        wait = 0.01
        while True:
            missing = sorted(expected - statuses.keys())
            if not missing or error is not None:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                raise NoReply(f"{key} (effector {', '.join(map(str, missing))})", timeout, self.client.endpoints)
            # Every addressed one the first time; afterwards the silent ones, one by one.
            asks = [effector] if not statuses else missing
            for e in asks:
                request = wire.ReproducerControl(command, time_scale, skill, e, requester)
                answered: set[int] = set()
                for r in self.client._replies(key, wire.encode(request), request.encoding(), "", left, every=True):
                    try:
                        st = self.client._decode(key, wire.ReproducerStatus, r)
                    except SkillspringError as exc:  # a refusal, or a payload that is no status
                        error = error or exc
                        continue
                    if st.robot != self.robot:
                        continue
                    if st.effector in answered:
                        raise RobotNotHeld(
                            f"robot `{self.robot}`: two reproducers answer for effector {st.effector}: a "
                            "misconfiguration (one reproducer per effector, --effector)",
                            [*statuses.values(), st],
                        )
                    answered.add(st.effector)
                    statuses[st.effector] = st
            if expected - statuses.keys() and error is None:
                time.sleep(min(wait, max(0.0, deadline - time.monotonic())))
                wait = min(2 * wait, 0.2)
        if error is not None:
            raise error
        out = [statuses[e] for e in sorted(statuses)]
        if command == wire.ControlCommand.STOP:
            driving = [st for st in out if st.state not in (wire.ReproducerState.Stopped, wire.ReproducerState.Idle)]
            if driving:
                names = ", ".join(f"effector {st.effector} is {st.state.name}" for st in driving)
                raise RobotNotHeld(f"robot `{self.robot}`: the Stop did not hold: {names}", out)
        return out

    def status(self, effector: int | None = None, timeout: float | None = None) -> wire.ReproducerStatus:
        """The status of the reproducer of ``effector`` (default: the lowest one of the robot;
        :meth:`statuses` lists each), changing nothing; ``.state`` is its
        :class:`~skillspring.ReproducerState`, ``.stale`` names its stale frames and their ages."""
        return self._control(wire.ControlCommand.STATUS, effector=effector, timeout=timeout)[0]

    def statuses(self, timeout: float | None = None) -> list[wire.ReproducerStatus]:
        """The status of every reproducer of the robot, by effector, changing nothing. Waits
        until every one has answered, at most ``timeout``; one missing is NoReply."""
        return self._control(wire.ControlCommand.STATUS, timeout=timeout)

    def start(self, effector: int | None = None, timeout: float | None = None) -> wire.ReproducerStatus:
        """Starts (or resumes) the skill's clock: ``Running`` once every streamed frame has a
        fresh pose, ``WaitingForFrames`` until then. Refused (Conflict, "no model yet") while
        a reproducer has no model: a Start is not kept for later. After the motion's end
        (``Done``) a Start replays it from the beginning."""
        return self._control(wire.ControlCommand.START, effector=effector, timeout=timeout)[0]

    def stop(self, effector: int | None = None, timeout: float | None = None) -> wire.ReproducerStatus:
        """Pauses the clock: the attractor holds where it is (``Stopped``, until a Start).
        Succeeds only when every addressed reproducer answers holding (``Stopped``, or
        ``Idle`` without a model); else :class:`~skillspring.errors.RobotNotHeld`."""
        return self._control(wire.ControlCommand.STOP, effector=effector, timeout=timeout)[0]

    def reset(self, effector: int | None = None, timeout: float | None = None) -> wire.ReproducerStatus:
        """Back to the start of the skill (t = 0), paused (``Stopped``, until a Start)."""
        return self._control(wire.ControlCommand.RESET, effector=effector, timeout=timeout)[0]

    def set_time_scale(
        self, scale: float, effector: int | None = None, timeout: float | None = None
    ) -> wire.ReproducerStatus:
        """The skill's clock runs ``scale`` times as fast as the wall clock (0 < scale <= 100);
        every reproducer of the robot by default, so both arms keep one pace."""
        if not math.isfinite(scale):
            raise InvalidInput("time scale must be a finite number")
        return self._control(
            wire.ControlCommand.SET_TIME_SCALE, time_scale=float(scale), effector=effector, timeout=timeout
        )[0]

    def select_skill(self, skill: str, effector: int | None = None, timeout: float | None = None) -> wire.ReproducerStatus:
        """Follows another skill (its latest model): the reproducer of ``effector`` only (one
        arm of a two-armed robot; the other keeps its skill), or every one of the robot."""
        return self._control(
            wire.ControlCommand.SELECT_SKILL, skill=check_name("skill", skill), effector=effector, timeout=timeout
        )[0]


def _reproducer_tokens(client: Client, pattern: str, timeout: float) -> dict[str, set[int]]:
    """The effectors of the reproducers whose tokens match ``pattern``, by robot; asked again
    (10 ms, doubling to 200 ms) until some answer or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    prefix = client.keys.prefix + "/alive/reproducer/"
    wait = 0.01
    while True:
        found: dict[str, set[int]] = {}
        for r in client.session.liveliness().get(pattern, timeout=max(0.001, deadline - time.monotonic())):
            if r.ok is None:
                continue
            rest = str(r.ok.key_expr)[len(prefix) :].split("/") if str(r.ok.key_expr).startswith(prefix) else []
            if len(rest) == 2 and rest[1].isdigit():
                found.setdefault(rest[0], set()).add(int(rest[1]))
        if found or time.monotonic() + wait >= deadline:
            return found
        time.sleep(wait)
        wait = min(2 * wait, 0.2)
