"""The training progress bar draws its last line once (with tqdm, and the plain lines without
it): the line of the iteration EM stopped at, its state done (with tqdm, full unless EM stopped
at max_iter without converging). No service: statuses made from
the golden JobStatus, as a job's progress publications would arrive."""

from __future__ import annotations

import dataclasses
import sys

from conftest import GOLDEN

from skillspring import wire
from skillspring.job import _progress_bar


def statuses(last: int = 37, max_iter: int = 100) -> list[wire.JobStatus]:
    """A job's progress: iterations 1 to ``last`` running, then done at ``last``."""
    base = wire.decode_bytes(wire.JobStatus, (GOLDEN / "JobStatus.bin").read_bytes())
    running = [
        dataclasses.replace(base, iteration=i, max_iter=max_iter, state=wire.JobState.RUNNING)
        for i in range(1, last + 1)
    ]
    return running + [dataclasses.replace(base, iteration=last, max_iter=max_iter, state=wire.JobState.DONE)]


def draw(capsys) -> str:
    bar = _progress_bar("reach", 1, 100)
    for s in statuses():
        bar(s)
    bar(None)
    return capsys.readouterr().err


def test_the_tqdm_bar_draws_its_last_line_once(capsys):
    import tqdm  # noqa: F401  (the bar is tqdm's: the test command installs it, tests/python/requirements.txt)

    out = draw(capsys)
    lines = [line for line in out.replace("\r", "\n").splitlines() if line.strip()]
    print(repr(out[-300:]))
    final = [line for line in lines if "state=done" in line]
    assert len(final) == 1, lines
    assert lines[-1] == final[0] and "37/" in final[0]


def test_without_tqdm_the_plain_lines_end_with_one_done_line(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    lines = draw(capsys).splitlines()
    print("\n".join(lines))
    done = [line for line in lines if " done" in line]
    assert len(done) == 1 and lines[-1] == done[0] and "iteration 37/100" in done[0]
