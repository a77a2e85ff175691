"""The paper's clapping task (Fig. 5, left; K = 4): each hand's motion is consistent in the
other hand's frame, and the box is irrelevant. Trains both arms through the trainer on
`skill synth --task clap` demonstrations, plans them in a new situation and writes clap.png:
the trails of the two hands and the box, and each frame's relevance for each arm.

    python examples/paper/clap.py --spawn --out figures/

Reported by the paper, and printed here: the other-hand frame dominates, the box is irrelevant.

    python examples/paper/clap.py --spawn --live --push --out figures/

With --live both arms then clap live on joint-sim, each hand in the other's live frame
(common.py says how): clap-live.png draws each hand's live path against its plan, and `clap
live: {...}` gives their distance, median and max in mm (measured on the 2-core VM: 29-30 and
39-69; the test asks for a median under 50). Mostly along x: coupled so, the hands' common
motion is free; the plans take it from the recorded other hand, live nothing moves it. With
--push also the Fig. 6 run: at the first clap the left hand is pushed outwards, 4 N for 1 s
(PUSH), and the free right hand follows it, keeping the clap. clap-push.png draws both hands'
lateral coordinate in the pushed and the unpushed run, and `clap push: {...}` gives how far each
is from the unpushed run along the push at its end: measured 121-128 mm for the pushed hand and
0.83-0.87 of that for the free one (the test asks for over 80 mm and a ratio of 0.7-1.0).

    python examples/paper/clap.py --spawn --live --push --robot mujoco --out figures/

Fig. 6 on two Franka Panda arms in MuJoCo (skillspring-mujoco from --bin-dir): the same runs,
the same push, each arm trained through the trainer and driven by its own reproducer; the
figures are clap-live-mujoco.png and clap-push-mujoco.png, the joint positions of each run
clap-mujoco.record.jsonl and clap-push-mujoco.record.jsonl (to render afterwards), and `clap
live joint side` and `clap push joint side` say what each run's arms met: the periods clamped
by each limit, each arm's largest |torque| / limit and smallest joint-limit margin. With
--push, both MuJoCo runs give the arms an apparent mass of 1 kg for outside forces
(--apparent-mass KG, default APPARENT_MASS; skillspring-mujoco's flag of the same name): the
compliant hand of the paper's humanoid and of joint-sim's 1 kg point mass. With their own
inertia (--apparent-mass 0: about 3 kg at the hand along the push) the pushed hand ends about
44 mm out instead of 128 (docs/mujoco.md).
"""

from __future__ import annotations

import sys

import common
import numpy as np

# The Fig. 6 push: at the first clap (t = 0.5 s) the left hand is pushed outwards (+y, away
# from the right hand) with 4 N, held for 1 s.
PUSH = (0.5, "left", (0.0, 4.0, 0.0), 1.0)
LATERAL = 1  # y, the robot's left: the axis the hands clap along
# The MuJoCo arms' apparent mass (kg) for outside forces in the pushed comparison: joint-sim's
# point mass.
APPARENT_MASS = 1.0


def figures(arms: dict) -> dict:
    out = {}
    for arm, a in arms.items():
        r = a["plan"].relevance
        j = {name: a["names"].index(name) for name in common.FRAMES}
        out[arm] = {"other_hand_min": float(r[:, j["other_hand"]].min()), "box_max": float(r[:, j["box"]].max())}
        print(f"{arm} arm: other_hand relevance >= {out[arm]['other_hand_min']:.4f}, box <= {out[arm]['box_max']:.2e}")
    return out


def options(p):
    p.add_argument("--push", action="store_true", help="with --live, also the Fig. 6 run: a push of one hand")
    p.add_argument("--apparent-mass", type=float, default=APPARENT_MASS, metavar="KG",
                   help=f"with --push --robot mujoco, the arms' apparent mass for outside forces in both runs "
                        f"(default {APPARENT_MASS:g}, joint-sim's point mass; 0: the arms' own inertia)")  # fmt: skip

    def check(args):
        if args.push and not args.live:
            return "--push needs --live"
        if not (args.apparent_mass == 0 or 0.1 <= args.apparent_mass <= 100):
            return f"--apparent-mass must be 0 or 0.1 to 100 kg, got {args.apparent_mass:g}"
        return None

    return check


def live(task: str, args, arms: dict, run) -> tuple[dict, list]:
    """A live run (how closely each hand follows its plan); with --push a second one, pushed
    (Fig. 6): each hand's lateral displacement from the unpushed run at the push's end, and
    the free hand's as a share of the pushed hand's."""
    plan = arms["right"]["plan"]
    seconds = plan.t[-1] - plan.t[0] + 1.0
    if args.push and args.robot == "mujoco" and args.apparent_mass > 0:
        args.joint_arg.append(f"--apparent-mass={args.apparent_mass:g}")  # both runs: the same arms
    free = run(seconds)
    lines = {"clap live": common.follow_figures(arms, free), "clap live joint side": free.joint}
    pictures = [common.live_figure(common.picture(args, "clap-live"), arms, free)]
    if args.push:
        pushed = run(seconds, push=PUSH)
        hand, (t0, t1) = PUSH[1], pushed.push
        other = common.ARMS[1 - common.ARMS.index(hand)]
        along = np.sign(PUSH[2][LATERAL])
        # How far each hand is from where it was in the unpushed run, along the push, at its end.
        shift = {arm: along * float(np.interp(t1, pushed.t[arm], pushed.x[arm][:, LATERAL])
                                    - np.interp(t1, free.t[arm], free.x[arm][:, LATERAL])) * 1000
                 for arm in common.ARMS}  # fmt: skip
        f = lines["clap push"] = {"pushed": hand, "force_n": float(np.linalg.norm(PUSH[2])), "push_s": [t0, t1],
                                  "pushed_mm": shift[hand], "free_mm": shift[other], "ratio": shift[other] / shift[hand]}  # fmt: skip
        lines["clap push joint side"] = pushed.joint
        print(f"push: by its end the {hand} hand is {f['pushed_mm']:.1f} mm further out than in the unpushed run, "
              f"the free {other} hand {f['free_mm']:.1f} mm ({f['ratio']:.2f} of it)")  # fmt: skip
        pictures.append(push_figure(common.picture(args, "clap-push"), free, pushed, hand))
    return lines, pictures


def push_figure(path, free, pushed, hand: str):
    """Both hands' lateral coordinate over time, pushed (solid) and unpushed (dashed), the
    push shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.8), constrained_layout=True)
    ax.axvspan(*pushed.push, color="0.9", zorder=0, label=f"push on the {hand} hand")
    for arm, color in (("right", "tab:blue"), ("left", "tab:red")):
        ax.plot(pushed.t[arm], pushed.x[arm][:, LATERAL], color=color, lw=1.6, label=f"{arm} hand, pushed run")
        ax.plot(free.t[arm], free.x[arm][:, LATERAL], "--", color=color, lw=1, label=f"{arm} hand, unpushed run")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("y (m), positive to the robot's left")
    ax.set_title(f"clapping live ({common.PLANT_LABELS[pushed.plant]}): the free hand follows the pushed one (Fig. 6)")
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(common.main(__doc__, "clap", 4, figures, live=live, options=options))
