"""The services on this machine, for examples, tests and a first try: a trainer, a robot's
joint side and its reproducers as separate processes on free loopback ports. The joint side is
one of :data:`PLANTS`: ``"joint-sim"`` (skillspring-joint-sim, a point mass per hand: the
default) or ``"mujoco"`` (skillspring-mujoco, two Franka Panda arms in MuJoCo), which take the
same flags for what they share.

>>> import skillspring as ss
>>> with ss.spawn(robot="arm", skills=["reach"]) as services:
...     with services.client() as c:
...         c.reproducer("arm").status()

Each process's zenoh session has multicast scouting off (the services' default without a
configuration file) and talks only on 127.0.0.1; a robot and its reproducers share an iceoryx2
prefix of their own, and the trainer keeps its data in a temporary directory, so that several
groups can run side by side. Every start waits until the process answers (the trainer: a demo
list; a reproducer: its status; the joint side: a push of no force) and fails with
:class:`~skillspring.errors.SpawnFailed`, its log's end included, when it exits or does not
answer within ``timeout``. :meth:`Services.stop` (also on leaving a ``with`` block, when a start
fails, and at the interpreter's exit) sends each process SIGINT, the last started first, and
SIGKILL to one still running after ``stop_timeout``.

The binaries are looked for in ``bin_dir``, else ``$SKILLSPRING_BIN_DIR``, else the directory
of ``$SKILL_BIN`` (the ``skill`` binary), else on ``PATH``, else in ``target/release`` of the
current directory or one of its parents (a checkout of the repository).
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import weakref
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .client import Client
from .errors import InvalidInput, NotFound, SkillspringError, SpawnFailed
from .keys import DEFAULT_PREFIX, Keys, check_name

TRAINER = "skillspring-trainer"
JOINT_SIM = "skillspring-joint-sim"
MUJOCO = "skillspring-mujoco"
# The joint sides a robot can have: plant name -> binary.
PLANTS = {"joint-sim": JOINT_SIM, "mujoco": MUJOCO}
REPRODUCER = "skillspring-reproducer"

# Distinct iceoryx2 prefixes for the robots of one Python process.
_robots = itertools.count()


def find_bin_dir(bin_dir=None) -> Path:
    """The directory holding the services' binaries (see the module's doc), or SpawnFailed
    naming the places looked at."""
    tried = []
    candidates = []
    if bin_dir is not None:
        candidates.append(("bin_dir", Path(bin_dir)))
    else:
        if os.environ.get("SKILLSPRING_BIN_DIR"):
            candidates.append(("$SKILLSPRING_BIN_DIR", Path(os.environ["SKILLSPRING_BIN_DIR"])))
        if os.environ.get("SKILL_BIN"):
            candidates.append(("$SKILL_BIN's directory", Path(os.environ["SKILL_BIN"]).parent))
        on_path = shutil.which(TRAINER)
        if on_path:
            candidates.append(("PATH", Path(on_path).parent))
        here = Path.cwd().resolve()
        candidates += [("target/release", d / "target" / "release") for d in (here, *here.parents)]
    for where, d in candidates:
        if (d / TRAINER).is_file():
            return d
        tried.append(f"{d} ({where})")
    raise SpawnFailed(
        f"{TRAINER} not found in {', '.join(tried[:4])}{' ...' if len(tried) > 4 else ''}: build with "
        "`cargo build --release --workspace`, or give bin_dir (or set SKILLSPRING_BIN_DIR)"
    )


def free_endpoint() -> str:
    """A loopback TCP endpoint on a port free now (the OS's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Process:
    """One started service: ``name`` (its label, unique in its group), ``proc`` (the
    :class:`subprocess.Popen`), ``log`` (stdout and stderr)."""

    def __init__(self, name: str, proc: subprocess.Popen, log: Path):
        self.name, self.proc, self.log = name, proc, log

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self, tail: int = 3000) -> str:
        """The end of its log (``tail`` characters)."""
        try:
            return self.log.read_text(errors="replace")[-tail:]
        except OSError:
            return ""

    def __repr__(self) -> str:
        state = "running" if self.alive else f"exited {self.proc.returncode}"
        return f"Process({self.name!r}, pid {self.proc.pid}, {state})"


def _stop(processes: list, timeout: float) -> dict:
    """SIGINT to each, the last started first, waiting at most ``timeout`` for each; then
    SIGKILL. The exit codes by name (negative: the signal that ended it)."""
    codes = {}
    for p in reversed(processes):
        if p.proc.poll() is None:
            try:
                p.proc.send_signal(signal.SIGINT)
                p.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                p.proc.kill()
                p.proc.wait()
        codes[p.name] = p.proc.returncode
    return codes


class Services:
    """A group of started services, stopped together (a context manager). ``endpoint`` is the
    trainer's (the one a :class:`~skillspring.Client` connects to), ``work`` the directory of
    the logs and the trainer's data, ``processes`` each :class:`Process` by name.

    Create it with :func:`spawn`, or ``Services(connect=ENDPOINT)`` to start robots and
    reproducers that join a trainer running elsewhere. ``prefix`` is every service's key
    prefix (``--prefix``), and the one its clients use."""

    def __init__(self, connect: str | None = None, *, bin_dir=None, work=None, timeout: float = 30.0,
                 stop_timeout: float = 10.0, env: dict | None = None, prefix: str = DEFAULT_PREFIX):  # fmt: skip
        if not (timeout > 0 and stop_timeout > 0):
            raise InvalidInput(f"timeout and stop_timeout must be positive, got {timeout}, {stop_timeout}")
        self.prefix = Keys(prefix).prefix  # checked as a client's
        self.bin_dir = find_bin_dir(bin_dir)
        self.timeout, self.stop_timeout = float(timeout), float(stop_timeout)
        self._own_work = work is None
        self.work = Path(tempfile.mkdtemp(prefix="skillspring-spawn-")) if work is None else Path(work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.endpoint = connect
        self.env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "info"), **(env or {})}
        self.processes: dict[str, Process] = {}
        self._order: list[Process] = []
        self._iox: dict[str, str] = {}
        # Stops the processes when this object is dropped or Python exits without stop().
        self._finalizer = weakref.finalize(self, _stop, self._order, self.stop_timeout)

    # ---- lifetime ----

    def stop(self) -> dict:
        """Stops every process (see the module's doc): their exit codes by name, 0 for a clean
        stop. Removes the work directory it made unless a process failed (its logs stay)."""
        codes = _stop(self._order, self.stop_timeout)
        if self._own_work and all(c == 0 for c in codes.values()):
            shutil.rmtree(self.work, ignore_errors=True)
        return codes

    def __enter__(self) -> "Services":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def check(self) -> None:
        """SpawnFailed if a process has exited, with its log's end."""
        for p in self._order:
            if not p.alive:
                raise SpawnFailed(f"{p.name} exited with {p.proc.returncode}: {_last_lines(p)}")

    def client(self, **kwargs) -> Client:
        """A :class:`~skillspring.Client` of the trainer under the group's prefix (keyword
        arguments as ``Client``'s)."""
        if self.endpoint is None:
            raise InvalidInput("no trainer: start one (start_trainer) or give Services(connect=...)")
        return Client(self.endpoint, **{"prefix": self.prefix, **kwargs})

    # ---- starting ----

    def _start(self, name: str, binary: str, args: list[str]) -> Process:
        if name in self.processes:
            raise InvalidInput(f"a process named `{name}` is already in this group")
        path = self.bin_dir / binary
        if not path.is_file():
            raise SpawnFailed(f"{path} not found: build with `cargo build --release --workspace`")
        log = self.work / f"{name}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen([str(path), *args], stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, env=self.env)  # fmt: skip
        p = Process(name, proc, log)
        self.processes[name] = p
        self._order.append(p)
        return p

    def _wait(self, p: Process, what: str, answers) -> None:
        """Polls ``answers()`` until true, at most ``timeout``; SpawnFailed if ``p`` exits."""
        deadline = time.monotonic() + self.timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            if not p.alive:
                raise SpawnFailed(f"{p.name} exited with {p.proc.returncode} before {what}: {_last_lines(p)}")
            try:
                if answers():
                    return
            except SkillspringError as e:
                last = e
            time.sleep(0.05)
        raise SpawnFailed(f"{p.name}: {what} within {self.timeout:g} s (last: {last}): {_last_lines(p)}")

    def start_trainer(self, *args: str, name: str = "trainer") -> Process:
        """skillspring-trainer listening on a free loopback port (``endpoint``), its data in
        ``work``; ``args`` are more of its flags. Waits until it lists demos."""
        if self.endpoint is not None:
            raise InvalidInput(f"this group has a trainer already: {self.endpoint}")
        for _ in range(3):  # the free port may be taken between choosing and binding it
            endpoint = free_endpoint()
            flags = ["--listen", endpoint, "--data-dir", str(self.work / f"{name}-data"), *self._prefix_flag()]
            p = self._start(name, TRAINER, [*flags, *args])
            if _listening(p, endpoint, self.timeout):
                break
            if p.alive:
                raise SpawnFailed(f"{p.name} did not listen on {endpoint} within {self.timeout:g} s: {_last_lines(p)}")
            if "in use" not in p.log_text():
                raise SpawnFailed(f"{p.name} exited with {p.proc.returncode}: {_last_lines(p)}")
            # Another port: this attempt is not one of the group's processes.
            self._order.remove(p)
            del self.processes[name]
        else:
            raise SpawnFailed(f"{name}: three free ports were taken before it could listen: {_last_lines(p)}")
        self.endpoint = endpoint
        with self.client(timeout=min(self.timeout, 5.0)) as c:

            def lists():
                try:
                    c.demos("spawn-probe")
                except NotFound:  # an answer: the skill has no demos
                    pass
                return True

            self._wait(p, "the trainer did not answer", lists)
        return p

    def iox_prefix(self, robot: str) -> str:
        """The iceoryx2 prefix of ``robot``'s joint side and reproducers in this group."""
        if robot not in self._iox:
            self._iox[robot] = f"ssp{os.getpid()}n{next(_robots)}_"
        return self._iox[robot]

    def _member(self, robot: str) -> list[str]:
        if self.endpoint is None:
            raise InvalidInput("start the trainer first (start_trainer), or give Services(connect=...)")
        return ["--robot", check_name("robot", robot), "--iox-prefix", self.iox_prefix(robot), "--connect", self.endpoint,
                *self._prefix_flag()]  # fmt: skip

    def _prefix_flag(self) -> list[str]:
        return [] if self.prefix == DEFAULT_PREFIX else ["--prefix", self.prefix]

    def start_robot(self, robot: str, *args: str, effectors: int = 1, start: Iterable | None = None,
                    name: str | None = None, plant: str = "joint-sim") -> Process:  # fmt: skip
        """The joint side of ``robot``, ``plant`` one of :data:`PLANTS` (skillspring-joint-sim
        by default), with ``effectors`` hands, ``start`` the position (x, y, z) of each (one
        triple, or one per effector); ``args`` are more of its flags (the plant's own ones
        too). Named ``PLANT-ROBOT`` unless ``name``. Waits until it takes a push (of no force,
        on effector 0), which MuJoCo does once its scene is loaded (0.2-1 s)."""
        binary = _plant_binary(plant)
        flags = self._member(robot) + ["--effectors", str(int(effectors))]
        if start is not None:
            starts = [list(start)] if _is_triple(start) else [list(s) for s in start]
            for s in starts:
                flags += ["--start", ",".join(f"{float(v):.9g}" for v in s)]
        p = self._start(name or f"{plant}-{robot}", binary, [*flags, *args])
        with self.client(timeout=min(self.timeout, 5.0)) as c:

            def pushed():
                c.push(robot, [0.0, 0.0, 0.0], 0.001, timeout=1.0)
                return True

            self._wait(p, f"{plant} of `{robot}` did not take a push", pushed)
        return p

    def start_reproducer(self, robot: str, skill: str, *args: str, effector: int = 0,
                         name: str | None = None) -> Process:  # fmt: skip
        """skillspring-reproducer of ``robot`` following ``skill``, driving ``effector``;
        ``args`` are more of its flags. Waits until its status names ``skill``."""
        flags = self._member(robot) + ["--skill", check_name("skill", skill), "--effector", str(int(effector))]
        p = self._start(name or f"reproducer-{robot}-{effector}", REPRODUCER, [*flags, *args])
        with self.client(timeout=min(self.timeout, 5.0)) as c:
            control = c.reproducer(robot)

            def answers():
                return any(s.skill == skill and getattr(s, "effector", effector) == effector
                           for s in control.statuses(timeout=1.0))  # fmt: skip

            self._wait(p, f"the reproducer of `{robot}` (effector {effector}) did not answer", answers)
        return p


def spawn(robot: str | None = None, skills: str | Sequence[str] = (), *, start=None, bin_dir=None, work=None,
          timeout: float = 30.0, stop_timeout: float = 10.0, env: dict | None = None,
          prefix: str = DEFAULT_PREFIX, plant: str = "joint-sim", robot_args: Sequence[str] = ()) -> Services:  # fmt: skip
    """Starts a trainer and, with ``robot``, its joint side (``plant``: skillspring-joint-sim,
    or ``"mujoco"``; ``robot_args`` more of its flags) and one reproducer per skill of
    ``skills`` (the first drives effector 0, the next effector 1: a robot with as many hands as
    skills, at least one), each answering before the next starts; ``start``: the hands' start
    positions (see :meth:`Services.start_robot`). Returns the running
    :class:`Services` (a context manager: leaving it stops them); SpawnFailed, with nothing
    left running, when one does not start. Services' methods start more."""
    skills = [skills] if isinstance(skills, str) else list(skills)
    if skills and robot is None:
        raise InvalidInput("reproducers need a robot: spawn(robot=..., skills=[...])")
    _plant_binary(plant)  # a wrong one refused before anything starts
    services = Services(bin_dir=bin_dir, work=work, timeout=timeout, stop_timeout=stop_timeout, env=env, prefix=prefix)
    try:
        services.start_trainer()
        if robot is not None:
            services.start_robot(robot, *robot_args, effectors=max(1, len(skills)), start=start, plant=plant)
            for effector, skill in enumerate(skills):
                services.start_reproducer(robot, skill, effector=effector)
    except SpawnFailed as e:
        services.stop()
        e.services = services  # their logs, kept in ``work``
        raise
    except BaseException:
        services.stop()
        raise
    return services


def _plant_binary(plant: str) -> str:
    """The binary of the joint side ``plant`` (:data:`PLANTS`), or InvalidInput naming them."""
    if plant not in PLANTS:
        raise InvalidInput(f"plant must be one of {', '.join(PLANTS)}, got `{plant}`")
    return PLANTS[plant]


def _is_triple(start) -> bool:
    """One position (x, y, z), not one per effector."""
    return np.ndim(start) == 1


def _listening(p: Process, endpoint: str, timeout: float) -> bool:
    """True once ``endpoint`` (tcp/HOST:PORT) accepts a connection; False if ``p`` exited or
    ``timeout`` passed."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and p.alive:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.02)
    return False


def _last_lines(p: Process, n: int = 5) -> str:
    lines = p.log_text().strip().splitlines()
    return " | ".join(lines[-n:]) if lines else f"(nothing in {p.log})"
