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
"""

from __future__ import annotations

import sys

import common
import numpy as np

# Where the box counts as on one side: its lateral coordinate in the torso frame (m; y is the
# robot's left).
SIDE = 0.2


def lateral(situation) -> np.ndarray:
    """The box's y in the torso frame at every step."""
    torso = situation.frames[common.FRAMES.index("torso")]
    A, b = np.asarray(torso.A), np.asarray(torso.b)
    box = common.box_path(situation)
    n = len(box)
    A = A if A.ndim == 3 else np.repeat(A[None], n, axis=0)
    b = b if b.ndim == 2 else np.repeat(b[None], n, axis=0)
    return np.einsum("nrc,nr->nc", A, box - b)[:, 1]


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


def shading(arms: dict) -> dict:
    t, s = arms["right"]["plan"].t, sides(arms)
    return {"marks": spans(t, s["right"], "R") + spans(t, s["left"], "L")}


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "track", 3, figures, figure_options=shading, input="task", init="kmeans"))
