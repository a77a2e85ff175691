"""What the three paper examples share (Calinon et al., Humanoids 2012, Section III, Fig. 5):
a trainer on loopback (--spawn) or at --connect, each arm's demonstrations from `skill synth
--task TASK --arm ARM` (data a user could equally have recorded), training through the trainer
with the paper's K, a plan in a new situation (a demonstration drawn with another seed: new
torso, box path and other-hand motion) and the Fig. 5 panel: the trails of the two hands and
the box from dark to bright, and each candidate frame's relevance over time (per world axis
with --per-axis).

Not yet here: the live run on joint-sim with two coupled arms (the issue's next step); the
plans are the trainer's, computed as `skill reproduce` does.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import skillspring as ss

REPO = Path(__file__).resolve().parents[4]
ARMS = ("right", "left")
FRAMES = ("box", "torso", "other_hand")
# Trails: the right hand, the left hand and the box, each from dark (start) to bright (end).
TRAIL_MAPS = {"right": "Blues", "left": "Reds", "box": "Greens"}
FRAME_COLORS = {"box": "tab:green", "torso": "tab:gray", "other_hand": "tab:purple"}


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default=ss.client.DEFAULT_ENDPOINT, help="the trainer's zenoh endpoint")
    p.add_argument("--spawn", action="store_true", help="start a trainer here (loopback) and stop it at the end")
    p.add_argument("--bin-dir", type=Path, default=REPO / "target" / "release", help="where skill and the services are")
    p.add_argument("--out", type=Path, default=Path("figures"), help="where the PNG and the plans go")
    p.add_argument("--seed", type=int, default=1, help="seed of the demonstrations")
    p.add_argument("--situation-seed", type=int, default=2026, help="seed of the new situation")
    return p


class Trainer:
    """skillspring-trainer on a free loopback port (for --spawn)."""

    def __init__(self, bin_dir: Path, work: Path):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        path = bin_dir / "skillspring-trainer"
        if not path.exists():
            sys.exit(f"{path} not found: build with `cargo build --release --workspace` or give --bin-dir")
        log = open(work / "trainer.log", "ab")
        self.proc = subprocess.Popen([str(path), "--listen", self.endpoint, "--data-dir", str(work / "data")],
                                     stdout=subprocess.DEVNULL, stderr=log)  # fmt: skip

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def synth(bin_dir: Path, task: str, arm: str, seed: int, out: Path, demos: int | None = None) -> ss.Demos:
    """`skill synth --task TASK --arm ARM` into ``out``, read back."""
    args = [str(bin_dir / "skill"), "synth", "--task", task, "--arm", arm, "--seed", str(seed), "-o", str(out)]
    if demos is not None:
        args += ["--demos", str(demos)]
    run = subprocess.run(args, capture_output=True, text=True, timeout=120)
    if run.returncode != 0:
        sys.exit(f"skill synth failed: {run.stderr.strip()}")
    return ss.load_demos(out)


def wait_for_trainer(client: ss.Client, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            client.demos("probe")
            return
        except ss.NotFound:
            return
        except ss.NoReply:
            time.sleep(0.1)
    sys.exit("timed out waiting for the trainer")


def learn_and_plan(args, task: str, components: int, **train) -> dict:
    """Each arm: synth, add to the trainer's skill `paper-TASK-ARM` (with --connect, on top of
    what it holds), train with K, plan in the new situation from that situation's first hand
    position. Returns per arm the plan, the situation's demo and the frame names."""
    work = Path(tempfile.mkdtemp(prefix=f"skillspring-paper-{task}-"))
    trainer = Trainer(args.bin_dir, work) if args.spawn else None
    out: dict = {}
    try:
        with ss.Client(trainer.endpoint if trainer else args.connect, timeout=30) as client:
            wait_for_trainer(client)
            for arm in ARMS:
                skill = f"paper-{task}-{arm}"
                demos = synth(args.bin_dir, task, arm, args.seed, args.out / f"{task}-{arm}.demos.json")
                new = synth(args.bin_dir, task, arm, args.situation_seed, work / f"{task}-{arm}.new.json", demos=1)
                client.add_demos(skill, demos)
                model = client.train(skill, components=components, progress=False, **train)
                situation = new.demos[0]
                plan = client.reproduce(skill, situation.frames, situation.x[0], input=situation.input,
                                        steps=len(situation.x))  # fmt: skip
                plan.save_npz(args.out / f"{task}-{arm}.plan.npz")
                print(f"{arm} arm: {len(demos.demos)} demos, model v{model.version} K={model.components} "
                      f"({model.iterations} EM iterations); plan of {len(plan.t)} steps")  # fmt: skip
                out[arm] = {"plan": plan, "situation": situation, "names": demos.frame_names}
    finally:
        if trainer:
            trainer.stop()
        shutil.rmtree(work, ignore_errors=True)
    return out


def box_path(situation: ss.Demo) -> np.ndarray:
    """The box frame's origin at every step, (N, 3)."""
    b = np.asarray(situation.frames[FRAMES.index("box")].b)
    return b if b.ndim == 2 else np.repeat(b[None], len(situation.x), axis=0)


def figure(task: str, arms: dict, out: Path, per_axis: bool = False, marks=None) -> Path:
    """The Fig. 5 panel: trails (left) and relevance timelines per arm (right: one row per arm,
    one column per world axis with ``per_axis``). ``marks``: (t0, t1, label) spans to shade."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 3 if per_axis else 1
    fig = plt.figure(figsize=(5 + 3.2 * cols, 6.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 1 + cols, width_ratios=[1.6] + [1] * cols)
    ax = fig.add_subplot(grid[:, 0], projection="3d")
    box = box_path(arms["right"]["situation"])
    for name, path in (("right", arms["right"]["plan"].x), ("left", arms["left"]["plan"].x), ("box", box)):
        # Dark at the start, bright at the end (these colour maps run from light to dark).
        colors = matplotlib.colormaps[TRAIL_MAPS[name]](np.linspace(0.95, 0.3, len(path)))
        label = name if name == "box" else f"{name} hand"
        ax.scatter(path[:, 0], path[:, 1], path[:, 2], c=colors, s=3, label=label)
    # Equal scales on the three axes, so the motion is seen as it is.
    points = np.vstack([arms["right"]["plan"].x, arms["left"]["plan"].x, box])
    ax.set_box_aspect(np.maximum(np.ptp(points, axis=0), 0.05))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{task}: hands and box, dark to bright")
    ax.legend(loc="upper left", markerscale=4)
    for row, arm in enumerate(ARMS):
        plan = arms[arm]["plan"]
        for c in range(cols):
            rax = fig.add_subplot(grid[row, 1 + c])
            for j, name in enumerate(arms[arm]["names"]):
                r = plan.relevance_axes[:, j, c] if per_axis else plan.relevance[:, j]
                rax.plot(plan.t, r, color=FRAME_COLORS.get(name, f"C{j}"), label=name)
            for t0, t1, label in marks or []:
                rax.axvspan(t0, t1, color="0.9", zorder=0)
                if row == 0 and c == 0:
                    rax.text((t0 + t1) / 2, 1.04, label, ha="center", fontsize=7)
            rax.set_ylim(-0.02, 1.08)
            rax.set_title(f"{arm} arm" + (f", axis {'xyz'[c]}" if per_axis else ""), fontsize=9)
            if row == 1:
                rax.set_xlabel("t (s)")
            if c == 0:
                rax.set_ylabel("relevance")
            if row == 0 and c == cols - 1:
                rax.legend(fontsize=7, loc="center right")
    path = out / f"{task}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(description: str, task: str, components: int, figures, argv=None, figure_options=None, **train) -> int:
    """One example from start to end: parse the flags, learn and plan both arms
    ([`learn_and_plan`]), ``figures(arms)`` (printing its lines, returning a dict), then the
    figures as one JSON line (the test reads it), the Fig. 5 panel and the picture written.
    ``figure_options(arms)`` gives the panel's options (``per_axis``, ``marks``)."""
    args = parser(description).parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    arms = learn_and_plan(args, task, components, **train)
    print(f"{task} figures: {json.dumps(figures(arms))}")
    path = figure(task, arms, args.out, **(figure_options(arms) if figure_options else {}))
    print(f"wrote {path}")
    return 0
