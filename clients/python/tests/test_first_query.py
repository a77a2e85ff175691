"""The first query of a new Client is answered: a reproducer's status and a joint-sim's push,
from 50 clients opened one after another in this process and from 10 separate processes
(issue: a third of them used to get NoReply within milliseconds, the reproducer's declaration
not having reached the new session yet). A client pointed at a closed port raises
ConnectionFailed within its timeout. Closed clients leave nothing for the services to dial:
their logs have no `Unable to connect to any locator of scouted peer` warning.

On loopback, zenoh multicast scouting off (the services' and the client's default); every
wait is bounded."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import BIN, free_port

import skillspring as ss

ROBOT = "firstq"
SCOUTED = "Unable to connect to any locator of scouted peer"

# A process asking as `first_queries` does, printing what it got as JSON.
IN_A_PROCESS = "import json, sys, test_first_query as t; print(json.dumps(t.first_queries(sys.argv[1])))"
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def services():
    with ss.spawn(robot=ROBOT, skills=["firstqskill"], bin_dir=BIN) as s:
        yield s


def first_queries(endpoint: str) -> dict:
    """A new client's first status and first push, in this process."""
    out = {}
    with ss.Client(endpoint, timeout=5) as c:
        for what, call in (("status", lambda: c.reproducer(ROBOT).status()),
                           ("push", lambda: c.push(ROBOT, [0.0, 0.0, 0.0], 0.001))):  # fmt: skip
            begun = time.monotonic()
            try:
                call()
                out[what] = "answered"
            except ss.SkillspringError as e:
                out[what] = f"{type(e).__name__}: {e}"
            out[what + "_ms"] = (time.monotonic() - begun) * 1000
    return out


def summary(runs: list[dict]) -> str:
    parts = []
    for what in ("status", "push"):
        ok = sum(r[what] == "answered" for r in runs)
        ms = sorted(r[what + "_ms"] for r in runs)
        parts.append(f"{what} {ok}/{len(runs)} answered (median {ms[len(ms) // 2]:.1f} ms, max {ms[-1]:.1f} ms)")
    return "; ".join(parts)


def test_the_first_query_of_50_clients_in_one_process_is_answered(services):
    runs = [first_queries(services.endpoint) for _ in range(50)]
    print(f"50 clients, one after another: {summary(runs)}")
    failed = [r for r in runs if r["status"] != "answered" or r["push"] != "answered"]
    assert not failed, failed[:3]


def test_the_first_query_of_10_processes_is_answered(services):
    procs = [subprocess.Popen([sys.executable, "-c", IN_A_PROCESS, services.endpoint], cwd=HERE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(10)]  # fmt: skip
    runs = []
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err[-2000:]
        runs.append(json.loads(out.strip().splitlines()[-1]))
    print(f"10 processes at once: {summary(runs)}")
    failed = [r for r in runs if r["status"] != "answered" or r["push"] != "answered"]
    assert not failed, failed[:3]


def test_without_asking_again_first_pushes_can_fail(services, monkeypatch):
    """The comparison (printed, not asserted: the race is the machine's): the same first push
    with the client's asking-again turned off."""
    monkeypatch.setattr(ss.client, "DISCOVERY", 0.0)
    runs = []
    for _ in range(20):
        with ss.Client(services.endpoint, timeout=5) as c:
            begun = time.monotonic()
            try:
                c.push(ROBOT, [0.0, 0.0, 0.0], 0.001)
                runs.append(None)
            except ss.NoReply:
                runs.append((time.monotonic() - begun) * 1000)
    failed = [ms for ms in runs if ms is not None]
    print(f"without asking again: {len(failed)} of 20 first pushes got NoReply"
          + (f", after {min(failed):.1f}-{max(failed):.1f} ms" if failed else ""))  # fmt: skip


def short_lived_clients(endpoint: str, **kwargs) -> None:
    """30 clients that ask the trainer once, and 10 that only open, each closed at once."""
    for _ in range(30):
        with ss.Client(endpoint, timeout=5, **kwargs) as c:
            with pytest.raises(ss.NotFound):
                c.demos("nothing")
    for _ in range(10):
        ss.Client(endpoint, timeout=5, **kwargs).close()
    time.sleep(3.0)  # the services dial a peer they hear of within a second


def scouted(services: ss.Services) -> dict:
    return {name: p.log_text(10**8).count(SCOUTED) for name, p in services.processes.items()}


def test_closed_clients_leave_no_scouted_peer_warnings(services):
    """After the clients above and these short-lived ones closed, neither the trainer nor the
    robot's services tried to dial one of them: a client listens nowhere, so the trainer's
    gossip gives them no address of it."""
    short_lived_clients(services.endpoint)
    found = scouted(services)
    print(f"`{SCOUTED}` lines: {found}")
    assert set(found.values()) == {0}, found


def test_clients_that_listen_leave_scouted_peer_warnings():
    """The comparison (printed, not asserted): the same clients listening on an ephemeral
    port, the client's old default."""
    with ss.spawn(robot=ROBOT + "l", skills=["firstqskill"], bin_dir=BIN) as services:
        short_lived_clients(services.endpoint, listen=["tcp/127.0.0.1:0"])
        print(f"listening clients: `{SCOUTED}` lines: {scouted(services)}")


def test_a_client_pointed_at_a_closed_port_raises_connection_failed_within_its_timeout():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for mode in ("peer", "client"):
        begun = time.monotonic()
        with pytest.raises(ss.ConnectionFailed, match=endpoint):
            ss.Client(endpoint, mode=mode, timeout=1.5)
        took = time.monotonic() - begun
        print(f"{mode} mode: ConnectionFailed after {took:.2f} s (timeout 1.5 s)")
        assert took < 1.5 + 5.0  # bounded by the timeout, with slack for a loaded machine
