"""examples/paper/{clap,track,sweep}.py run from start to end through a trainer they start on
loopback (--spawn), write their Fig. 5 panel, and the relevance patterns the paper reports hold
in the plans they print (the same patterns clients/cli/tests/paper_tasks.rs checks offline, here
through the trainer and the Python client)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import BIN

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "paper"


def run(task: str, tmp_path: Path) -> dict:
    pytest.importorskip("matplotlib", reason="the examples draw with matplotlib (skillspring[plot])")
    out = tmp_path / task
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{task}.py"), "--spawn", "--bin-dir", str(BIN), "--out", str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    print(done.stdout)
    assert done.returncode == 0, done.stderr[-3000:]
    written = [Path(p) for p in re.findall(r"^wrote (.+)$", done.stdout, re.M)]
    assert [p.name for p in written] == [f"{task}.png"]
    assert written[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return json.loads(re.search(rf"^{task} figures: (.+)$", done.stdout, re.M).group(1))


def test_clapping_follows_the_other_hand_and_ignores_the_box(tmp_path):
    for arm, f in run("clap", tmp_path).items():
        assert f["other_hand_min"] > 0.9 and f["box_max"] < 0.05, (arm, f)


def test_sweeping_is_vertical_in_the_torso_frame_and_ignores_the_box(tmp_path):
    for arm, f in run("sweep", tmp_path).items():
        assert f["ratio_min"] >= 5.0 and f["box_max"] < 0.05, (arm, f)


def test_tracking_switches_hands_with_the_side_of_the_box(tmp_path):
    figures = run("track", tmp_path)
    expected = {("right", "right"): "box", ("right", "left"): "torso", ("left", "right"): "torso", ("left", "left"): "box"}
    for (arm, side), frame in expected.items():
        f = figures[arm][side]
        assert f["steps"] > 100, (arm, side, f)
        mean = f["mean"]
        assert max(mean, key=mean.get) == frame, (arm, side, f)
        # Mostly, not always: where the box dwells at the ends of its path, box and torso share.
        assert f["most_relevant"][frame] >= 0.9 * f["steps"], (arm, side, f)
