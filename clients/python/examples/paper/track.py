"""The paper's tracking task (Fig. 5, middle; K = 3), learned from five continuous
demonstrations of 40 s: the box moves on an S path, the right hand points at it while it is on
the right, the left hand while it is on the left; the unused hand rests in the torso frame. The
box position is the input (`--input task`, k-means start). Trains both arms through the trainer
on `skill synth --task track --demos 5` demonstrations, plans them in a new situation and writes
track.png: the trails of the two hands and the box, and each frame's relevance for each arm,
with the spans where the box is on the right (R) or the left (L) shaded. Five, not one: from one
demo the input's Gaussians are too narrow for a new box path, and in the new situation the plan
had the resting hand follow the box half a metre from its rest.

    python examples/paper/track.py --spawn --out figures/

Reported by the paper, and printed here: the object frame is relevant for the tracking hand,
the robot (torso) frame for the resting one.

    python examples/paper/track.py --spawn --live --out figures/

With --live both arms then track the box live on joint-sim along the situation's whole S path
(40 s; common.py says how), and track-live.png draws each hand's live path against its plan,
the box's sides shaded. Printed as `track live: {...}`: while the box is on a hand's side, that
hand's distance to its plan and to where the demos point (POINT), median and max in mm.
Measured on the 2-core VM: 10.7 mm (right) and 7.6 mm (left) from the plans, 34 mm from the
target, which the plans themselves miss by 29 and 25 mm (medians); the test asks for under 40
and 100 mm. The maxima (53-96 mm) are the coupling's: live, each arm's other-hand frame is the
other live hand, not the recorded one the plans were computed with.

    python examples/paper/track.py --spawn --live --robot mujoco --out figures/

The same on two Franka Panda arms in MuJoCo (skillspring-mujoco from --bin-dir):
track-live-mujoco.png, the joint positions in track-mujoco.record.jsonl, and `track live joint side` with the periods
clamped by each limit and each arm's largest |torque| / limit and smallest joint-limit margin.

    python examples/paper/track.py --spawn --live --orientation --out figures/

With --orientation the demos carry the hands' orientations (`skill synth --orientation`: the
tool axis, the hand's local z, points at the box while the hand points; the other-hand frame
turns with the other hand's orientation, as a robot measures its wrist), the skills learn them,
and live the reproducers alone turn the wrists, joint-sim's or with --robot mujoco the arms'
(no `--wrist` script: each starts at its hand's first orientation). Every live run prints `track pointing: {...}`: while the box
is on a hand's side, the angle between that hand's local z (its measured rotation, as joint-sim
publishes it) and the direction from the hand to the box (the situation's box at the same time),
median and p90 in degrees; the same angle along the situation for the wrists unturned by the
skill (`unturned_deg`: the `--wrist` script's orientations, with --orientation the start held);
the axis's angle from where the demos point (`from_point_deg`: without the hand's position
error) and how far each wrist turned from its start over the run (`turned_deg`); and with
orientation the angle between the measured orientation and the skill's attractor q̂ in its
telemetry (`to_attractor_deg`), the plan's own angle (`plan_deg`) and the live axis's angle to
the plan's (`to_plan_z_deg`). Measured on the 2-core VM: 7.4 deg (right) and 4.5-4.8 deg (left)
on joint-sim, 9.0-9.5 and 4.9 deg on the MuJoCo arms (median; the issue's bound is 15); see
clients/python/tests/test_paper_examples.py.
"""

from __future__ import annotations

import sys

import common
import numpy as np

import skillspring as ss

# The demonstrations (40 s each) the skills learn from.
DEMOS = 5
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


def degrees(angle: np.ndarray) -> dict:
    """Median and p90 of angles (rad), in degrees."""
    return {"median": float(np.degrees(np.median(angle))), "p90": float(np.degrees(np.percentile(angle, 90)))}


def off_axis(z: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The angles (rad) between the axes ``z`` (M, 3) and the directions (M, 3)."""
    cos = np.einsum("nd,nd->n", z, direction) / (np.linalg.norm(z, axis=1) * np.linalg.norm(direction, axis=1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def between(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The rotation angles (rad) between unit quaternions ``q`` and ``p`` (M, 4), q ~ -q."""
    return 2 * np.arccos(np.clip(np.abs(np.einsum("nd,nd->n", q, p)), 0.0, 1.0))


def pointing(arms: dict, got, t: np.ndarray, box: np.ndarray) -> dict:
    """While the box is on a hand's side: its local z's angle to the direction hand -> box, live
    and without the skill's turning along the situation (``unturned_deg``: the --wrist script's
    orientations, or with orientation the start held), and the live orientation's to q̂, the
    plan's to the box. Printed."""
    out = {}
    for e, (arm, side) in enumerate(sides(arms).items()):
        on_side = side[np.clip(np.round(got.t[arm] / (t[1] - t[0])).astype(int), 0, len(t) - 1)]
        live = off_axis(got.A[arm][:, :, 2], common.at(got.t[arm], t, box) - got.x[arm])[on_side]
        plan = arms[arm]["plan"]
        # The script's wrist: the other arm's other-hand frame (common.run_live); its first, the
        # start, held with orientation. At the situation's own hand.
        other = arms[common.ARMS[1 - e]]["situation"]
        turns = common.moving(other.frames[common.FRAMES.index("other_hand")], len(t))[0]
        turns = turns if plan.q is None else turns[:1].repeat(len(t), axis=0)
        unturned = off_axis(turns[:, :, 2], box - arms[arm]["situation"].x)[side]
        f = out[arm] = {"samples": int(on_side.sum()), "live_deg": degrees(live), "unturned_deg": degrees(unturned)}
        # The same axis from where the demos point (its error without the hand's position's),
        # and how far the wrist turned from its start over the whole run.
        k = np.clip(np.round(got.t[arm] / (t[1] - t[0])).astype(int), 0, len(t) - 1)
        A_box = common.moving(arms[arm]["situation"].frames[common.FRAMES.index("box")], len(t))[0]
        f["from_point_deg"] = degrees(off_axis(got.A[arm][:, :, 2], -(A_box @ POINT[arm])[k])[on_side])
        turned = np.arccos(np.clip((np.einsum("ij,nij->n", got.A[arm][0], got.A[arm]) - 1) / 2, -1.0, 1.0))
        f["turned_deg"] = {**degrees(turned), "max": float(np.degrees(turned.max()))}
        if plan.q is not None:  # the plan's own, offline, and the live axis's angle to the plan's
            z = np.array([ss.rotation_from_quaternion(q)[:, 2] for q in plan.q])
            f["plan_deg"] = degrees(off_axis(z, box - plan.x)[side])
            f["to_plan_z_deg"] = degrees(off_axis(got.A[arm][:, :, 2], z[k])[on_side])
        ticks = got.telemetry[arm]
        steered = ticks[~np.isnan(ticks[:, 10:14]).any(axis=1)]
        f["telemetry"], f["with_attractor"] = len(ticks), len(steered)
        if len(steered):
            f["to_attractor_deg"] = degrees(between(steered[:, 3:7], steered[:, 10:14]))
        print(f"{arm} hand live, box on the {arm} ({f['samples']} samples): its local z {f['live_deg']['median']:.1f} deg "
              f"from the box (median; p90 {f['live_deg']['p90']:.1f}); unturned by the skill "
              f"{f['unturned_deg']['median']:.1f} deg; {len(steered)} of {len(ticks)} telemetry samples with q̂"
              + (f", the hand {f['to_attractor_deg']['median']:.1f} deg from it (median)" if len(steered) else ""))  # fmt: skip
    return out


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
    lines = {"track live": out, "track pointing": pointing(arms, got, t, b), "track live joint side": got.joint}
    return lines, [picture]


def options(p) -> None:
    p.add_argument("--orientation", action="store_true",
                   help="demos with the hands' orientations: the skills learn them and, live, turn the wrists")  # fmt: skip


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "track", 3, figures, figure_options=shading, live=live, options=options,
                         input_frame="box", input="task", init="kmeans", demos=DEMOS))  # fmt: skip
