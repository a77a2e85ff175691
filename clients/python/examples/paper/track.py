"""The paper's tracking task (Fig. 5, middle; K = 3), learned from one continuous
demonstration: the box moves on an S path, the right hand points at it while it is on the
right, the left hand while it is on the left; the unused hand rests in the torso frame. The box
position is the input (`--input task`, k-means start). Trains both arms through the trainer on
`skill synth --task track` demonstrations, plans them in a new situation and writes track.png:
the trails of the two hands and the box, and each frame's relevance for each arm, with the
spans where the box is on the right (R) or the left (L) shaded.

    python examples/paper/track.py --spawn --out figures/

Reported by the paper, and printed here: the object frame is relevant for the tracking hand,
the robot (torso) frame for the resting one.

    python examples/paper/track.py --spawn --live --out figures/

With --live both arms then track the box live on joint-sim along the situation's whole S path
(40 s; common.py says how), and track-live.png draws each hand's live path against its plan,
the box's sides shaded. Printed as `track live: {...}`: while the box is on a hand's side, that
hand's distance to its plan and to where the demos point (POINT), median and max in mm.
Measured on the 2-core VM: 20-24 mm (right) and 9.6-11 mm (left) from the plans, 65-69 mm from
the target, which the plans themselves miss by 48 and 55 mm (medians); the test asks for under
40 and 100 mm. The maxima (120-230 mm) are the coupling's: live, each arm's other-hand frame is
the other live hand, which is up to 0.8 m from the recorded one the plans were computed with;
planned with the live left hand as its other hand, the right plan is 10 mm from the live right
hand (median over the run).

    python examples/paper/track.py --spawn --live --robot mujoco --out figures/

The same on two Franka Panda arms in MuJoCo (skillspring-mujoco from --bin-dir):
track-live-mujoco.png, the joint positions in track-mujoco.record.jsonl, and `track live joint side` with the periods
clamped by each limit and each arm's largest |torque| / limit and smallest joint-limit margin.
"""

from __future__ import annotations

import sys

import common
import numpy as np

# Where the box counts as on one side: its lateral coordinate in the torso frame (m; y is the
# robot's left).
SIDE = 0.2
# Where the demos point: the pointing hand's place in the box frame (POINT_RIGHT, POINT_LEFT of
# services/model/src/bimanual.rs).
POINT = {"right": np.array([-0.18, -0.06, 0.04]), "left": np.array([-0.18, 0.06, 0.04])}


def lateral(situation) -> np.ndarray:
    """The box's y in the torso frame at every step."""
    A, b = common.moving(situation.frames[common.FRAMES.index("torso")], len(situation.x))
    return np.einsum("nrc,nr->nc", A, common.box_path(situation) - b)[:, 1]


def spans(t: np.ndarray, mask: np.ndarray, label: str) -> list:
    """The runs of ``mask`` as (t0, t1, label)."""
    out, start = [], None
    for n, m in enumerate(mask):
        if m and start is None:
            start = n
        if start is not None and (not m or n == len(mask) - 1):
            out.append((float(t[start]), float(t[n]), label))
            start = None
    return out


def sides(arms: dict) -> dict:
    """Steps with the box on the robot's right and on its left."""
    y = lateral(arms["right"]["situation"])
    return {"right": y < -SIDE, "left": y > SIDE}


def figures(arms: dict) -> dict:
    out = {}
    for arm, a in arms.items():
        r = a["plan"].relevance
        names = a["names"]
        out[arm] = {}
        for side, mask in sides(arms).items():
            mean = r[mask].mean(axis=0)
            best = np.bincount(r[mask].argmax(axis=1), minlength=len(names))
            out[arm][side] = {"steps": int(mask.sum()), "mean": dict(zip(names, map(float, mean))),
                              "most_relevant": dict(zip(names, map(int, best)))}  # fmt: skip
            top = names[int(mean.argmax())]
            print(f"{arm} arm, box on the {side} ({mask.sum()} steps): {top} most relevant on average "
                  f"({mean.max():.3f}), and at {best.max()} steps of {mask.sum()}")  # fmt: skip
    return out


def shading(arms: dict, t=None) -> dict:
    t, s = arms["right"]["plan"].t if t is None else t, sides(arms)
    return {"marks": spans(t, s["right"], "R") + spans(t, s["left"], "L")}


def live(task: str, args, arms: dict, run) -> tuple[dict, list]:
    """Both arms live along the situation's whole S path; while the box is on a hand's side,
    that hand's distance to its plan and to the point the demos point at (mm)."""
    plan, situation = arms["right"]["plan"], arms["right"]["situation"]
    t = plan.t - plan.t[0]
    got = run(t[-1])
    A, b = common.moving(situation.frames[common.FRAMES.index("box")], len(t))
    out = {}
    for arm, side in sides(arms).items():
        on_side = side[np.clip(np.round(got.t[arm] / (t[1] - t[0])).astype(int), 0, len(t) - 1)]
        target = b + A @ POINT[arm]
        planned = arms[arm]["plan"].x
        f = out[arm] = {
            "samples": int(on_side.sum()),
            "to_plan_mm": common.millimetres(common.to_plan(arms, got, arm)[on_side]),
            "to_target_mm": common.millimetres(
                np.linalg.norm(got.x[arm] - common.at(got.t[arm], t, target), axis=1)[on_side]
            ),
            # The plan's own distance there, what the live run is to be judged against.
            "plan_to_target_mm": common.millimetres(np.linalg.norm(planned - target, axis=1)[side]),
        }
        print(f"{arm} hand live ({common.PLANT_LABELS[got.plant]}), box on the {arm} ({f['samples']} samples): {f['to_plan_mm']['median']:.1f} mm from "
              f"its plan (median; max {f['to_plan_mm']['max']:.1f}), {f['to_target_mm']['median']:.1f} mm from where "
              f"the demos point (max {f['to_target_mm']['max']:.1f}; the plan {f['plan_to_target_mm']['median']:.1f}, "
              f"max {f['plan_to_target_mm']['max']:.1f})")  # fmt: skip
    picture = common.live_figure(common.picture(args, "track-live"), arms, got, **shading(arms, t))
    return {"track live": out, "track live joint side": got.joint}, [picture]


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "track", 3, figures, figure_options=shading, live=live, input_frame="box",
                         input="task", init="kmeans"))  # fmt: skip
