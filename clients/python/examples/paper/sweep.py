"""The paper's sweeping task (Fig. 5, right; K = 6, 3-D): the demonstrations vary in the
horizontal plane, not in the vertical. Trains both arms through the trainer on `skill synth
--task sweep` demonstrations, plans them in a new situation and writes sweep.png: the trails of
the two hands and the box, and each frame's relevance per world axis for each arm.

    python examples/paper/sweep.py --spawn --out figures/

Reported by the paper, and printed here: the robot (torso) frame is relevant only along the
vertical axis, the hands coordinate, the box is irrelevant.

With --live (common.py) both arms then sweep live on joint-sim: sweep-live.png and `sweep live:
{...}`, each hand's distance to its plan (mm). Vertically the hands keep to the plan; the
horizontal, where only the other hand's frame holds them, drifts (measured: 43 mm median).
With --robot mujoco, on two Franka Panda arms in MuJoCo: sweep-live-mujoco.png, the joint
positions in sweep-mujoco.record.jsonl, and `sweep live joint side` (what the arms' limits did).
"""

from __future__ import annotations

import sys

import common

VERTICAL = 2


def figures(arms: dict) -> dict:
    out = {}
    for arm, a in arms.items():
        r = a["plan"].relevance_axes  # (N, P, D)
        torso, box = a["names"].index("torso"), a["names"].index("box")
        horizontal = r[:, torso, :VERTICAL].max(axis=1)
        f = out[arm] = {
            "torso_vertical_min": float(r[:, torso, VERTICAL].min()),
            "torso_horizontal_max": float(horizontal.max()),
            "ratio_min": float((r[:, torso, VERTICAL] / horizontal).min()),
            "box_max": float(r[:, box, :].max()),
        }
        print(f"{arm} arm: torso vertical relevance >= {f['torso_vertical_min']:.3f}, horizontal <= "
              f"{f['torso_horizontal_max']:.3f} (ratio >= {f['ratio_min']:.1f}); box <= {f['box_max']:.3f} on every axis")  # fmt: skip
    return out


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "sweep", 6, figures, figure_options=lambda arms: {"per_axis": True}))
