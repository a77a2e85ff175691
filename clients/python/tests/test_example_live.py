"""The main job's live example (examples/live.py, which `bash deploy/example.sh` runs) from
start to end on the built binaries: a trainer, a robot and a reproducer on loopback, a skill
trained, run at 1 kHz and pushed. Its printed figures are within sane bounds and its pictures
are written."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import BIN, need_mujoco

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "live.py"
REPO = Path(__file__).resolve().parents[3]
PNG = b"\x89PNG\r\n\x1a\n"


def can_render() -> bool:
    """The rendered frame needs libosmesa6 (deploy/mujoco-setup.sh --render)."""
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None


def run(tmp_path: Path, robot: str) -> tuple[str, dict]:
    """examples/live.py as example.sh runs it (from the checkout, OUT a relative path as its
    default): its output and OUT/live-summary.json."""
    out = tmp_path / "example-out"
    r = subprocess.run([sys.executable, str(EXAMPLE), "--robot", robot, "--out", os.path.relpath(out, REPO),
                        "--bin-dir", str(BIN)],
                       capture_output=True, text=True, timeout=300, cwd=REPO,
                       env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    print(r.stdout)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((out / "live-summary.json").read_text())
    # The few lines a user reads, each there.
    for line in ("push: ", "end: the hand ended", "loop: state-to-command latency p99", "joint side: period work p99",
                 "wrote "):  # fmt: skip
        assert re.search(f"^{re.escape(line)}", r.stdout, re.M), (line, r.stdout)
    for f in summary["files"]:
        data = (REPO / f).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, f
    return r.stdout, summary


def check_figures(s: dict, push_mm: float, end_mm: float) -> None:
    push = s["push"]
    # The push moved the hand off the plan, well beyond where it was just before.
    assert push["peak_mm"] > push_mm and push["peak_mm"] > 3 * push["before_mm"], push
    assert 0 < push["peak_after_s"] < 0.6, push
    assert s["end_mm"] < end_mm and s["plan_end_mm"] < 10, s
    assert s["loop"] is not None and s["loop"]["ticks"] > 1000, s["loop"]
    assert s["joint"] is not None and s["joint"]["periods_after_attach"] > 2000, s["joint"]


# Measured on the MuJoCo arms at K^P = 400 (the example's): the push 10 N up for 0.1 s moved
# the hand 18-19 mm off the plan (apparent mass 1 kg), the hand ended 8-10 mm from the goal.
def test_the_live_example_on_the_mujoco_arms_reacts_to_the_push_and_ends_near_the_goal(tmp_path):
    need_mujoco()
    out, s = run(tmp_path, "mujoco")
    assert s["plant"] == "mujoco", out
    check_figures(s, push_mm=8, end_mm=25)
    names = {Path(f).name for f in s["files"]}
    assert {"live-paths.png", "live.png"} <= names, names
    if can_render():
        assert any(n.startswith("frame-") for n in names), (names, out)
        assert "render failed" not in out, out
    else:
        # deploy/test.sh installs it (as root): under CI=true its absence is a failure.
        assert os.environ.get("CI") != "true", "libosmesa6 is missing under CI=true"
        print("no rendered frame checked: libosmesa6 is missing (deploy/mujoco-setup.sh --render)")


# Measured on joint-sim's point mass: 19-20 mm off the plan, 1.7 mm from the goal (the plan's).
def test_the_live_example_on_joint_sim_reacts_to_the_push_and_ends_at_the_goal(tmp_path):
    out, s = run(tmp_path, "joint-sim")
    assert s["plant"] == "joint-sim", out
    check_figures(s, push_mm=8, end_mm=10)
    assert {Path(f).name for f in s["files"]} == {"live-paths.png", "live.png"}
