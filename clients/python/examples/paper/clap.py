"""The paper's clapping task (Fig. 5, left; K = 4): each hand's motion is consistent in the
other hand's frame, and the box is irrelevant. Trains both arms through the trainer on
`skill synth --task clap` demonstrations, plans them in a new situation and writes clap.png:
the trails of the two hands and the box, and each frame's relevance for each arm.

    python examples/paper/clap.py --spawn --out figures/

Reported by the paper, and printed here: the other-hand frame dominates, the box is irrelevant.
"""

from __future__ import annotations

import sys

import common


def figures(arms: dict) -> dict:
    out = {}
    for arm, a in arms.items():
        r = a["plan"].relevance
        j = {name: a["names"].index(name) for name in common.FRAMES}
        out[arm] = {"other_hand_min": float(r[:, j["other_hand"]].min()), "box_max": float(r[:, j["box"]].max())}
        print(f"{arm} arm: other_hand relevance >= {out[arm]['other_hand_min']:.4f}, box <= {out[arm]['box_max']:.2e}")
    return out


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "clap", 4, figures))
