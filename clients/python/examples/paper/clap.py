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


def main(argv=None) -> int:
    args = common.parser(__doc__).parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    arms = common.learn_and_plan(args, "clap", components=4)
    figures = {}
    for arm, a in arms.items():
        r = a["plan"].relevance
        j = {name: a["names"].index(name) for name in common.FRAMES}
        figures[arm] = {"other_hand_min": float(r[:, j["other_hand"]].min()), "box_max": float(r[:, j["box"]].max())}
        print(f"{arm} arm: other_hand relevance >= {figures[arm]['other_hand_min']:.4f}, box <= {figures[arm]['box_max']:.2e}")
    common.summary("clap", figures, common.figure("clap", arms, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
