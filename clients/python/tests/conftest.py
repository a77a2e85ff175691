"""The real services for the client's tests: skillspring-trainer, -reproducer and -joint-sim,
built by the README's test command (``deploy/test.sh``), started as separate processes on free
loopback ports (``skillspring.spawn``, or ``Service`` for a test that needs its own flags),
each test module with its own data directory and iceoryx2 prefix."""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

import skillspring as ss

REPO = Path(__file__).resolve().parents[3]
BIN = Path(os.environ.get("SKILLSPRING_BIN_DIR", REPO / "target" / "release"))
GOLDEN = REPO / "proto" / "golden"

# The one rule for a missing prerequisite lives in tests/python/conftest.py: loaded from its
# file, since both conftest modules are named `conftest`.
_spec = importlib.util.spec_from_file_location("skillspring_tests_python_conftest", REPO / "tests" / "python" / "conftest.py")
_rules = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_rules)
skip_or_fail = _rules.skip_or_fail


def binary(name: str) -> Path:
    path = BIN / name
    if not path.exists():
        pytest.fail(f"{path} is not built: run `cargo build --release --workspace` (deploy/test.sh does)")
    return path


def need_mujoco():
    """Skips (printing its reason) a test that needs the MuJoCo robot's binary when it is not
    built; under CI=true, fails instead (the test command builds it)."""
    if not (BIN / "skillspring-mujoco").is_file():
        skip_or_fail(f"no {BIN / 'skillspring-mujoco'} (cargo build --release --workspace after deploy/mujoco-setup.sh)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """A running service process; its stderr goes to a log file shown when a test fails."""

    def __init__(self, name: str, args: list[str], log: Path):
        self.name, self.log = name, log
        self.file = open(log, "ab")
        self.proc = subprocess.Popen(
            [str(binary(name)), *args],
            stdout=subprocess.DEVNULL,
            stderr=self.file,
            env={**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "info")},
        )

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, timeout: float = 10.0, sig: int = signal.SIGTERM) -> int | None:
        """Sends ``sig`` (SIGINT: as an operator's Ctrl-C), waits at most ``timeout``, then
        kills it; its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.file.close()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def wait_until(check, timeout: float, what: str):
    """Polls ``check`` (bounded: at most ``timeout`` seconds) until it returns a truthy value."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            v = check()
            if v:
                return v
        except ss.SkillspringError as e:
            last = e
        time.sleep(0.05)
    pytest.fail(f"{what} within {timeout} s (last error: {last})")


@pytest.fixture(scope="session")
def trainer(tmp_path_factory):
    """A trainer on a free loopback port, started by ``skillspring.spawn`` (it answered a demo
    list); yields its :class:`~skillspring.Services` (``.endpoint``)."""
    binary("skillspring-trainer")
    services = ss.Services(bin_dir=BIN, work=tmp_path_factory.mktemp("trainer"))
    try:
        services.start_trainer()
    except BaseException:
        services.stop()
        raise
    yield services
    codes = services.stop()
    assert codes == {"trainer": 0}, f"the trainer exited with {codes}:\n{services.processes['trainer'].log_text()}"


@pytest.fixture
def client(trainer):
    with ss.Client(trainer.endpoint, timeout=10.0) as c:
        yield c
