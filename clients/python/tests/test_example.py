"""examples/reach.py runs from start to end (it starts its own services on loopback with
--spawn): the user's first program keeps working, and its figures are written."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import BIN

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "reach.py"


def test_the_reach_example_runs_and_writes_its_figures(tmp_path):
    out = tmp_path / "figures"
    run = subprocess.run(
        [sys.executable, str(EXAMPLE), "--spawn", "--bin-dir", str(BIN), "--out", str(out)],
        capture_output=True, text=True, timeout=240, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    print(run.stdout)
    assert run.returncode == 0, run.stderr[-3000:]
    written = [Path(p) for p in re.findall(r"^wrote (.+)$", run.stdout, re.M)]
    assert {p.name for p in written} == {"paths.png", "attractor.png", "relevance.png", "loglik.png", "live.png"}
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The plan and the live run both end at the new goal.
    plan_mm = float(re.search(r"plan: ends ([0-9.]+) mm", run.stdout).group(1))
    live_mm = float(re.search(r"the hand ends ([0-9.]+) mm", run.stdout).group(1))
    assert plan_mm < 20 and live_mm < 20, run.stdout
