"""The whole system, live: a trainer, a robot and its reproducer on loopback, a skill taught,
run at 1 kHz and pushed mid-motion (the main job, `bash deploy/example.sh`).

1. Start skillspring-trainer, the robot's joint side (skillspring-mujoco: two Franka Panda arms
   in MuJoCo, the right one driven; or skillspring-joint-sim, a point mass) and a
   skillspring-reproducer of the right hand (skillspring.spawn: free loopback ports).
2. Send eight demonstrations of reach.py's reach (a goal approached along its x axis), scaled
   by 0.4 and placed in front of the right shoulder, and train there (a progress bar).
3. Plan the skill in a new situation (the trainer), stream its frames at 50 Hz, start the
   skill, push the hand mid-motion and record the loop's telemetry.
4. Write OUT/live-paths.png (the planned and live paths, top and side views, the push marked),
   OUT/live.png (each axis against time), with MuJoCo a rendered frame at the push's peak
   (OUT/frame-*.png), and print what happened: how far the push moved the hand, how far from
   the goal it ended, the loop's figures.

    python examples/live.py --out example-out/                # on MuJoCo's arms
    python examples/live.py --robot joint-sim --out example-out/

MuJoCo falls back to joint-sim, saying so, when it cannot run here (skillspring-mujoco not
built, its engine library or the Franka Panda model of gymnasium-robotics missing). The
binaries come from --bin-dir (default target/release of this repository).
"""

from __future__ import annotations

import argparse
import ctypes.util
import dataclasses
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import skillspring as ss
import skillspring.plot as ssplot
from skillspring.spawn import MUJOCO

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reach  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
ROBOT, SKILL = "arms", "reach"
# The right shoulder (docs/mujoco.md: the base at -0.25, -0.25, -0.4; the shoulder 0.333 m
# above it) and where reach.py's origin goes, scaled by SCALE: the demos start 0.41-0.45 m and
# end 0.57-0.64 m from the shoulder, in front of it (the new situation: 0.42 and 0.62 m), within
# the arm's reach.
SHOULDER = np.array([-0.25, -0.25, -0.067])
ORIGIN = SHOULDER + np.array([0.42, 0.0, -0.1])
SCALE = 0.3
# The push: force (N), duration (s), at the skill's clock (s; the demos take 2 s).
PUSH = (np.array([0.0, 0.0, 10.0]), 0.1, 1.0)
# The stiffness K^P (1/s^2, eq. 1's): four times the default, since the arm's forces that the
# controller does not cancel hold the hand off the attractor by about 1/K^P (measured at the
# goal: 27 mm at 100, 9 mm at 400).
KP = 400.0
# The MuJoCo hand's apparent mass for outside forces (kg; skillspring-mujoco --apparent-mass).
APPARENT_MASS = 1.0
# After the push: the window in which its peak is looked for (s of robot time).
PUSH_WINDOW = 0.6
# After the skill's end: the longest wait for the hand to settle (s).
SETTLE = 3.0


def placed(x: np.ndarray) -> np.ndarray:
    """A position of reach.py's task in front of the right shoulder."""
    return ORIGIN + SCALE * np.asarray(x)


def make_demos(seed: int) -> ss.Demos:
    """reach.py's eight demonstrations, scaled and placed (the frames with them)."""
    d = reach.make_demos(np.random.default_rng(seed))
    demos = [ss.Demo.checked(placed(x.x), [(f.A, placed(f.b)) for f in x.frames]) for x in d.demos]
    return ss.Demos(d.dt, d.frame_names, demos)


def situation():
    """reach.py's new situation, placed: the start and goal frames, and the hand's start."""
    start = placed([-0.05, 0.12, 0.04])
    return [(np.eye(3), start), (reach.rot_z(0.55), placed([0.66, -0.2, 0.18]))], start


def mujoco_missing(bin_dir: Path) -> str | None:
    """Why MuJoCo cannot run here before trying (its binary not built), else None."""
    if not (bin_dir / MUJOCO).is_file():
        return f"{bin_dir / MUJOCO} is not built"
    return None


def start_services(args, work: Path, start: np.ndarray) -> tuple[ss.Services, str]:
    """The trainer, the robot and its reproducer; the plant that runs (MuJoCo's arms, or
    joint-sim when MuJoCo cannot run here)."""
    plant = args.robot
    if plant == "mujoco":
        why = mujoco_missing(args.bin_dir)
        if why is None:
            try:
                return _spawn(args, work, start, "mujoco"), "mujoco"
            except ss.SpawnFailed as e:
                text = str(e)
                # Only a missing Franka model or engine library: any other failure is one.
                if not any(s in text for s in ("Franka Panda model", "libmujoco")):
                    sys.exit(f"the services did not start: {e}")
                why = text
        print(f"note: MuJoCo cannot run here ({why[:400]}); running on joint-sim instead")
        plant = "joint-sim"
    try:
        return _spawn(args, work, start, plant), plant
    except ss.SpawnFailed as e:
        sys.exit(f"the services did not start: {e}")


def _spawn(args, work: Path, start: np.ndarray, plant: str) -> ss.Services:
    flags = ["--stats", str(work / "joint.stats.json")]
    if plant == "mujoco":
        # The hand meets a push as joint-sim's 1 kg point mass does, not with the arm's own
        # inertia (about 3 kg at the hand), as clap.py's pushed runs.
        flags += ["--record", str(args.out / "live.record.jsonl"), "--apparent-mass", str(APPARENT_MASS)]
    return ss.spawn(ROBOT, [SKILL], start=start, plant=plant, robot_args=flags, bin_dir=args.bin_dir,
                    work=work / plant)  # fmt: skip


def run(client: ss.Client, frames, last_stats: dict) -> tuple[list, float]:
    """The live run: frames streamed, Start, the push at PUSH's time; the telemetry after Start
    and the push's skill time."""
    control = client.reproducer(ROBOT)
    stop = threading.Event()
    streamer = threading.Thread(target=reach.stream_frames, args=(client, SKILL, frames, stop), daemon=True)
    streamer.start()
    try:
        with client.loop_stats(ROBOT, callback=lambda m: last_stats.update(m=m), effector=0), \
                client.telemetry(ROBOT, effector=0) as telemetry:  # fmt: skip
            live, pushed_at = reach.run_pushed(client, control, ROBOT, telemetry, PUSH[:2], PUSH[2], SETTLE)
            # One more loop statistics message (every second), of the whole run.
            deadline = time.monotonic() + 2.5
            seen_ticks = last_stats["m"].ticks if "m" in last_stats else -1
            while time.monotonic() < deadline and last_stats.get("m") and last_stats["m"].ticks == seen_ticks:
                time.sleep(0.05)
    finally:
        stop.set()
        streamer.join()
    if pushed_at is None:
        sys.exit("the skill ended before the push")
    return live, pushed_at


def push_figures(live: list, plan, pushed_at: float) -> dict:
    """How far the push moved the hand: the hand's distance from the plan (at the skill's clock
    of each sample) just before the push and its peak within PUSH_WINDOW after it (robot time)."""
    seq = np.array([s.state_seq for s in live], dtype=np.int64)
    t = np.array([s.t for s in live])
    x = np.array([s.x for s in live])
    on_plan = np.stack([np.interp(t, plan.t, plan.x[:, d]) for d in range(x.shape[1])], axis=1)
    off = np.linalg.norm(x - on_plan, axis=1)
    k = int(np.nonzero(t >= pushed_at)[0][0])
    window = np.nonzero((seq >= seq[k]) & (seq <= seq[k] + PUSH_WINDOW * 1000))[0]
    peak = int(window[np.argmax(off[window])])
    return {"before_mm": 1000 * off[max(k - 1, 0)], "peak_mm": 1000 * off[peak],
            "peak_after_s": (seq[peak] - seq[k]) * 0.001, "push_seq": int(seq[k]), "first_seq": int(seq[0]),
            "push_index": k, "peak_index": peak}  # fmt: skip


def paths_figure(path: Path, live: list, plan, frames, pushed: dict) -> Path:
    """The planned and live paths, top (x-y) and side (x-z) views, the push's span on the live
    path and its force as an arrow."""
    x = np.array([s.x for s in live])
    seq = np.array([s.state_seq for s in live])
    during = (seq >= pushed["push_seq"]) & (seq <= pushed["push_seq"] + PUSH[1] * 1000)
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    for ax, (i, j), view in zip(fig.subplots(1, 2), [(0, 1), (0, 2)], ["top view", "side view"]):
        ax.plot(plan.x[:, i], plan.x[:, j], color="0.6", lw=3, label="plan (trainer)")
        ax.plot(x[:, i], x[:, j], color="tab:blue", lw=1.4, label="live hand (telemetry)")
        ax.plot(x[during, i], x[during, j], color="tab:red", lw=3.5, label=f"during the push ({PUSH[1]:g} s)")
        p = pushed["peak_index"]
        ax.plot(*x[p, [i, j]], "x", color="tab:red", ms=9, mew=2, label="the push's peak")
        k = pushed["push_index"]
        f = PUSH[0] / np.linalg.norm(PUSH[0]) * 0.05
        ax.annotate("", xy=x[k, [i, j]] + f[[i, j]], xytext=x[k, [i, j]],
                    arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.6))  # fmt: skip
        for (_, b), name, m in zip(frames, ["start", "goal"], ["o", "*"]):
            ax.plot(b[i], b[j], m, color="k", ms=9, label=f"{name} frame")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("yz"[j - 1] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(view)
        ax.grid(True, lw=0.4, alpha=0.5)
    fig.axes[0].legend(fontsize="small")
    fig.suptitle(f"Planned and live paths, pushed {np.linalg.norm(PUSH[0]):g} N up at t = {PUSH[2]:g} s")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


def render_frame(out: Path, at: float) -> Path | None:
    """MuJoCo's picture at ``at`` (s of simulated time) from the recording, or None (said why)."""
    record = out / "live.record.jsonl"
    if not record.is_file():
        print(f"note: no {record}: no rendered frame")
        return None
    if ctypes.util.find_library("OSMesa") is None:
        print("note: libosmesa6 is missing (bash deploy/mujoco-setup.sh --render as root): no rendered frame")
        return None
    r = subprocess.run([sys.executable, "-m", "skillspring.render", str(record), "--frames", f"{at:.3f}",
                        "--out", str(out)], capture_output=True, text=True)  # fmt: skip
    if r.returncode != 0:
        print(f"note: the render failed: {(r.stderr or r.stdout).strip()[-400:]}")
        return None
    frames = sorted(out.glob(f"frame-{at:.3f}s.png"))
    return frames[0] if frames else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=["mujoco", "joint-sim"], default="mujoco", help="the joint side (default mujoco)")
    p.add_argument("--out", type=Path, default=Path("example-out"), help="where the pictures and logs go")
    p.add_argument("--bin-dir", type=Path, default=REPO / "target" / "release")
    p.add_argument("--seed", type=int, default=7, help="of the demonstrations")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    work = args.out / "services"
    # A run of its own: no demos of an earlier one in the trainer's data, no earlier pictures.
    shutil.rmtree(work, ignore_errors=True)
    for old in [*args.out.glob("frame-*.png"), args.out / "live.record.jsonl"]:
        old.unlink(missing_ok=True)
    demos = make_demos(args.seed)
    ss.save_demos(args.out / "live.demos.json", demos)
    frames, start = situation()
    goal = frames[1][1]

    services, plant = start_services(args, work, start)
    label = {"mujoco": "MuJoCo's right arm", "joint-sim": "joint-sim's point mass"}[plant]
    print(f"== {label}, a trainer and a reproducer on loopback (logs: {services.work})")
    last_stats: dict = {}
    try:
        with services.client(timeout=10) as client:
            print(f"== sending {len(demos.demos)} demonstrations and training")
            for d in demos.demos:
                client.add_demo(SKILL, d.x, frames=dict(zip(demos.frame_names, d.frames)), dt=demos.dt)
            model = client.train(SKILL, components=4, max_iter=200, kp=KP)
            print(f"model v{model.version}: K={model.components}, {model.iterations} EM iterations")
            plan = client.reproduce(SKILL, frames, start, steps=300)
            plan.save_npz(args.out / "plan.npz")
            control = client.reproducer(ROBOT)
            reach.wait_for("the reproducer's model", lambda: control.status().model_version >= model.version, 20)
            print(f"== running the skill live at 1 kHz, pushing the hand at t = {PUSH[2]:g} s")
            live, pushed_at = run(client, frames, last_stats)
    finally:
        codes = services.stop()
    if any(codes.values()):
        print(f"note: exit codes {codes} (logs in {services.work})")
    try:
        joint = json.loads((work / "joint.stats.json").read_text())
    except (OSError, ValueError) as e:
        joint = None
        print(f"note: the joint side's statistics are unreadable: {e}")

    pushed = push_figures(live, plan, pushed_at)
    end_mm = 1000 * np.linalg.norm(live[-1].x - goal)
    written = [paths_figure(args.out / "live-paths.png", live, plan, frames, pushed)]
    push_label = f"push: {np.linalg.norm(PUSH[0]):g} N up for {PUSH[1]:g} s"
    written.append(ssplot.live(live, plan, args.out / "live.png", pushes=[(pushed_at, push_label, PUSH[1])]))
    if plant == "mujoco":
        # The recording's clock is the joint side's periods from its first: state_seq x 1 ms.
        frame = render_frame(args.out, (pushed["push_seq"] + pushed["peak_after_s"] * 1000) * 0.001)
        if frame is not None:
            written.append(frame)

    summary = {
        "plant": plant,
        "push": {"force_n": PUSH[0].tolist(), "duration_s": PUSH[1], "at_s": pushed_at,
                 **{k: pushed[k] for k in ("peak_mm", "peak_after_s", "before_mm")}},  # fmt: skip
        "end_mm": end_mm,
        "plan_end_mm": 1000 * np.linalg.norm(plan.x[-1] - goal),
        "loop": None if last_stats.get("m") is None else dataclasses.asdict(last_stats["m"]),
        "joint": None if joint is None else {
            "work_p99_us": (joint.get("work_us") or {}).get("p99"),
            **{k: joint.get(k) for k in ("missed_after_attach", "periods_after_attach", "limited_periods")}},
        "files": [str(w) for w in written],
    }  # fmt: skip
    (args.out / "live-summary.json").write_text(json.dumps(summary, indent=1))
    report(summary, label)
    return 0


def report(summary: dict, label: str) -> None:
    """What happened, in a few lines."""
    push, loop, joint = summary["push"], summary["loop"], summary["joint"]
    print(f"== what happened, on {label}")
    print(f"push: {np.linalg.norm(push['force_n']):g} N up for {push['duration_s']:g} s at t = {push['at_s']:.2f} s: "
          f"the hand went {push['peak_mm']:.1f} mm off the plan ({push['peak_after_s']:.2f} s later; "
          f"{push['before_mm']:.1f} mm before)")  # fmt: skip
    print(f"end: the hand ended {summary['end_mm']:.1f} mm from the goal (the plan {summary['plan_end_mm']:.1f} mm)")
    if loop is not None:
        print(f"loop: state-to-command latency p99 {loop['latency_p99_us']:.1f} us (p50 {loop['latency_p50_us']:.1f}, "
              f"max {loop['latency_max_us']:.1f}), tick p99 {loop['tick_p99_us']:.1f} us, {loop['late_ticks']} late "
              f"of {loop['ticks']} ticks")  # fmt: skip
    else:
        print("loop: no loop statistics arrived from the reproducer")
    if joint is not None:
        print(f"joint side: period work p99 {joint['work_p99_us']:.1f} us, {joint['missed_after_attach']} missed "
              f"commands of {joint['periods_after_attach']} periods after the first, {joint['limited_periods']} "
              "periods clamped by a limit")  # fmt: skip
    print("wrote " + ", ".join(summary["files"]))


if __name__ == "__main__":
    sys.exit(main())
