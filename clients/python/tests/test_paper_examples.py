"""examples/paper/{clap,track,sweep}.py run from start to end through a trainer they start on
loopback (--spawn), write their Fig. 5 panel, and the relevance patterns the paper reports hold
in the plans they print (the same patterns clients/cli/tests/paper_tasks.rs checks offline, here
through the trainer and the Python client). With --live the two arms run on joint-sim, each by
its own reproducer: the tracking hand follows its plan, and in clapping the free hand follows
the pushed one (Fig. 6)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import BIN, need_mujoco

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "paper"


def run(task: str, tmp_path: Path, *flags: str, pictures: tuple = ()) -> str:
    """The example's stdout, once it wrote its panel and then ``pictures``."""
    out = tmp_path / task
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{task}.py"), "--spawn", "--bin-dir", str(BIN), "--out", str(out), *flags],
        capture_output=True, text=True, timeout=600, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    print(done.stdout)
    assert done.returncode == 0, done.stderr[-3000:]
    written = [Path(p) for p in re.findall(r"^wrote (.+)$", done.stdout, re.M)]
    assert [p.name for p in written] == [f"{task}.png", *pictures]
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return done.stdout


def figures(stdout: str, label: str) -> dict:
    """The JSON line ``label: {...}`` the example printed."""
    return json.loads(re.search(rf"^{label}: (.+)$", stdout, re.M).group(1))


def test_clapping_follows_the_other_hand_and_ignores_the_box(tmp_path):
    for arm, f in figures(run("clap", tmp_path), "clap figures").items():
        assert f["other_hand_min"] > 0.9 and f["box_max"] < 0.05, (arm, f)


def test_sweeping_is_vertical_in_the_torso_frame_and_ignores_the_box(tmp_path):
    for arm, f in figures(run("sweep", tmp_path), "sweep figures").items():
        assert f["ratio_min"] >= 5.0 and f["box_max"] < 0.05, (arm, f)


def test_tracking_switches_hands_with_the_side_of_the_box(tmp_path):
    found = figures(run("track", tmp_path), "track figures")
    expected = {("right", "right"): "box", ("right", "left"): "torso", ("left", "right"): "torso", ("left", "left"): "box"}
    for (arm, side), frame in expected.items():
        f = found[arm][side]
        assert f["steps"] > 100, (arm, side, f)
        mean = f["mean"]
        assert max(mean, key=mean.get) == frame, (arm, side, f)
        # Mostly, not always: where the box dwells at the ends of its path, box and torso share.
        assert f["most_relevant"][frame] >= 0.9 * f["steps"], (arm, side, f)


# The live bounds, with margins over what was measured on the 2-core VM (5 runs of clap; track
# from 5 demos, 2 runs each). Tracking, while the box is on a hand's side: the hand is 10.7 mm
# (right) and 7.6 mm (left) from its plan (median, max 96 / 53), 34 mm from where the demos
# point (the plan itself 29 and 25 mm); with one demo the plans missed the new situation's
# box path (the hand resting half a metre from where it should have pointed: the input's
# Gaussians were too narrow for it) and live they were 20-24 / 9.6-11 mm away. Clapping: 29-30
# mm from the plans (median); pushed 4 N for 1 s, the pushed hand moved 121-128 mm and the free
# one 0.83-0.87 of that.


def test_tracking_live_each_hand_follows_its_plan_while_the_box_is_on_its_side(tmp_path):
    out = run("track", tmp_path, "--live", pictures=("track-live.png",))
    for arm, f in figures(out, "track live").items():
        assert f["samples"] > 1000, (arm, f)
        assert f["to_plan_mm"]["median"] < 40, (arm, f)
        assert f["to_target_mm"]["median"] < 100, (arm, f)
    # Without orientation the --wrist script turns the wrists (as the mocap frames turn), no
    # skill commands one, and the tool axis does not point at the box (measured 105-109 deg).
    for arm, f in figures(out, "track pointing").items():
        assert f["with_attractor"] == 0 and f["telemetry"] > 1000, (arm, f)
        assert f["live_deg"]["median"] > 45, (arm, f)


# Tracking with orientation (the 15 deg), measured on the 2-core VM (3 runs): the right
# hand's tool axis 7.4 deg from the box (median, p90 13.5-13.8), the left hand's 4.5-4.8 (p90
# 11). The skill turns the wrists (no script, up to 40-44 deg): each follows its q̂ to 2.3-2.7
# deg (median) and the plan's axis to 1.3-1.4 deg; from where the demos point the axis is
# 3.7-4.4 deg off the box, the plans themselves 5.6 and 4.3 deg; the hands 9.6-11.1 and 9.3-9.9
# mm from their plans. With one demo instead of 5 the right hand pointed 16.5 deg off: its plan
# missed the new box path (see above).
def test_tracking_live_with_orientation_the_skill_turns_each_wrist_to_point_at_the_box(tmp_path):
    out = run("track", tmp_path, "--live", "--orientation", pictures=("track-live.png",))
    for arm, f in figures(out, "track pointing").items():
        assert f["samples"] > 1000 and f["with_attractor"] == f["telemetry"] > 1000, (arm, f)
        assert f["live_deg"]["median"] < 15, (arm, f)
        assert f["to_attractor_deg"]["median"] < 8 and f["to_plan_z_deg"]["median"] < 5, (arm, f)
        assert f["from_point_deg"]["median"] < 10 and f["plan_deg"]["median"] < 15, (arm, f)
        assert f["turned_deg"]["max"] > 30, (arm, f)
    for arm, f in figures(out, "track live").items():
        assert f["to_plan_mm"]["median"] < 40, (arm, f)


def test_clapping_live_the_free_hand_follows_the_pushed_one(tmp_path):
    out = run("clap", tmp_path, "--live", "--push", pictures=("clap-live.png", "clap-push.png"))
    for arm, f in figures(out, "clap live").items():
        assert f["samples"] > 300 and f["to_plan_mm"]["median"] < 50, (arm, f)
    f = figures(out, "clap push")
    assert f["pushed_mm"] > 80, f
    assert 0.7 < f["ratio"] < 1.0, f


# On the MuJoCo arms (docs/mujoco.md), measured: 26.2 / 29.8 mm from the plans (median), no
# period clamped; pushed with the example's apparent mass of 1 kg, the pushed hand 128 mm out
# and the free one 0.85 of it (43 mm on the arms' own inertia). The bounds are issue 24's.
def test_clapping_live_on_the_mujoco_arms_the_free_hand_follows_the_pushed_one(tmp_path):
    need_mujoco()
    out = run("clap", tmp_path, "--live", "--push", "--robot", "mujoco",
              pictures=("clap-live-mujoco.png", "clap-push-mujoco.png"))  # fmt: skip
    for arm, f in figures(out, "clap live").items():
        assert f["samples"] > 300 and f["to_plan_mm"]["median"] < 40, (arm, f)
    joint = figures(out, "clap live joint side")
    assert joint["plant"] == "mujoco" and joint["limited"]["periods"] == 0, joint
    for arm, a in joint["arms"].items():
        assert a["max_torque_ratio"] < 1 and a["min_joint_limit_margin_rad"] > 0, (arm, a)
    f = figures(out, "clap push")
    assert f["pushed_mm"] > 60, f
    assert 0.6 < f["ratio"] < 1.0, f


# Measured on the MuJoCo arms (5 demos): 9.4 mm (right) and 8.0 mm (left) from the plans;
# joint-sim 10.7 / 7.6. The bound is issue 24's. The joints do not reach their stops.
def test_tracking_live_on_the_mujoco_arms_each_hand_follows_its_plan_while_the_box_is_on_its_side(tmp_path):
    need_mujoco()
    out = run("track", tmp_path, "--live", "--robot", "mujoco", pictures=("track-live-mujoco.png",))
    for arm, f in figures(out, "track live").items():
        assert f["samples"] > 1000 and f["to_plan_mm"]["median"] < 40, (arm, f)
    joint = figures(out, "track live joint side")
    assert joint["plant"] == "mujoco", joint
    for arm, a in joint["arms"].items():
        assert a["min_joint_limit_margin_rad"] > 0, (arm, a)


# With orientation on the MuJoCo arms, measured (2 runs): the right hand's tool axis 9.0-9.5 deg
# from the box (median; p90 19.8 and 39), the left's 4.9 (p90 9.2); each hand 2.9-3.7 deg from
# its q̂, 16.9-18.5 (right) and 26.4-27.3 mm (left) from its plan. Turning the wrists takes the
# arms into their joint limits (the right arm's smallest margin 0.0007 and -0.04 rad, the clamp
# holding it there; 8 700-8 900 periods clamped by a joint's position), so the margin is
# reported, not bounded.
def test_tracking_live_with_orientation_on_the_mujoco_arms_the_skill_points_each_hand_at_the_box(tmp_path):
    need_mujoco()
    out = run("track", tmp_path, "--live", "--orientation", "--robot", "mujoco", pictures=("track-live-mujoco.png",))
    for arm, f in figures(out, "track pointing").items():
        assert f["samples"] > 1000 and f["with_attractor"] == f["telemetry"] > 1000, (arm, f)
        assert f["live_deg"]["median"] < 15 and f["to_attractor_deg"]["median"] < 8, (arm, f)
    for arm, f in figures(out, "track live").items():
        assert f["to_plan_mm"]["median"] < 40, (arm, f)
    assert figures(out, "track live joint side")["plant"] == "mujoco"
