"""What the three paper examples share (Calinon et al., Humanoids 2012, Section III, Fig. 5):
a trainer on loopback (--spawn) or at --connect, each arm's demonstrations from `skill synth
--task TASK --arm ARM` (data a user could equally have recorded), training through the trainer
with the paper's K, a plan in a new situation (a demonstration drawn with another seed: new
torso, box path and other-hand motion) and the Fig. 5 panel: the trails of the two hands and
the box from dark to bright, and each candidate frame's relevance over time (per world axis
with --per-axis).

The plans are the trainer's, computed as `skill reproduce` does. With --live both arms then run
in the same situation at 1 kHz on skillspring-joint-sim (two effectors: the right hand 0, the
left hand 1), each by its own skillspring-reproducer following its arm's skill (`--effector N`):
the box streamed along the situation's path in real time, the torso fixed where the situation
starts, and each arm's other-hand frame the other effector's live pose (`effector:N`: its
position and its wrist's orientation from the same period's robot state). Both arms start
together (autostart, held until the box's first pose), and the hands' measured paths are
recorded from joint-sim's effector poses (the plant's own measurement, at 200 Hz).

With --robot mujoco the joint side is skillspring-mujoco instead: two Franka Panda arms in
MuJoCo (effector 0 the right arm, 1 the left), torque-controlled from the same command boards,
with the same flags, pushes and effector poses. Its joint positions are recorded at 50 Hz into
OUT/TASK-mujoco.record.jsonl (OUT/TASK-push-mujoco.record.jsonl for a pushed run), to be rendered
afterwards; its live figures are named TASK-live-mujoco.png (and so on). Each live run ends with
the joint side's figures from its statistics (`--stats`): the periods clamped by each limit and,
on MuJoCo, each arm's largest |torque| / limit and its smallest joint-limit margin, printed and
as the JSON line `TASK live joint side: {...}`. --joint-arg gives the joint side more of its
flags (MuJoCo's --base-offset to move both bases, --payload, ...).

The wrists turn as the situation's hands do: joint-sim starts each at its hand's orientation
(`--orientation`) and turns it through the situation's orientations (`--wrist` keyframes) on
the skill's clock (`--wrist-clock drive`: from the first command, when the box's first pose
starts both arms). With unturned wrists each hand would aim at the wrong side of the other (in
clapping the other hand's frame is turned by pi: live, the two hands ran off sideways
together, 285-295 mm median from their plans). A task's --orientation (tracking's) trains on
the hands' orientations, and the skills turn the wrists instead: no script, each wrist starts
at its hand's first orientation.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import skillspring as ss
from skillspring.record import quaternion_of

# Where a task puts MuJoCo's arms, if not at their default (skillspring-mujoco --base-offset,
# m): the sweep reaches 0.99 m forward, out of reach of the default bases (0.25 m behind the
# torso frame, where clapping and tracking have room), so the robot steps up to the table.
MUJOCO_PLACEMENT = {"sweep": "0.4,0,-0.1"}

REPO = Path(__file__).resolve().parents[4]
ARMS = ("right", "left")
FRAMES = ("box", "torso", "other_hand")
# Trails: the right hand, the left hand and the box, each from dark (start) to bright (end).
TRAIL_MAPS = {"right": "Blues", "left": "Reds", "box": "Greens"}
FRAME_COLORS = {"box": "tab:green", "torso": "tab:gray", "other_hand": "tab:purple"}
# Effector poses per second from joint-sim: the live record.
POSE_RATE = 200
# Wrist keyframes per second of the situation (slerped between by joint-sim).
WRIST_RATE = 20
# The joint sides --live can run on (skillspring.spawn's plants), as figures name them.
PLANT_LABELS = {"joint-sim": "joint-sim", "mujoco": "MuJoCo"}
# The joint side's limits, as its statistics count the periods clamped by each.
LIMITS = ("acceleration", "velocity", "workspace", "torque", "torque_rate", "joint_position", "joint_velocity")


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default=ss.client.DEFAULT_ENDPOINT, help="the trainer's zenoh endpoint")
    p.add_argument("--spawn", action="store_true", help="start a trainer here (loopback) and stop it at the end")
    p.add_argument("--bin-dir", type=Path, default=REPO / "target" / "release", help="where skill and the services are")
    p.add_argument("--out", type=Path, default=Path("figures"), help="where the PNG and the plans go")
    p.add_argument("--seed", type=int, default=1, help="seed of the demonstrations")
    p.add_argument("--situation-seed", type=int, default=2026, help="seed of the new situation")
    p.add_argument("--live", action="store_true", help="then run both arms live on --robot's joint side (from --bin-dir)")
    p.add_argument("--robot", choices=sorted(PLANT_LABELS), default="joint-sim",
                   help="the joint side of --live: joint-sim (a point mass per hand) or mujoco (two Franka Panda "
                        "arms in MuJoCo, skillspring-mujoco)")  # fmt: skip
    p.add_argument("--joint-arg", action="append", default=[], metavar="ARG",
                   help="one more flag for the joint side of --live, repeatable, e.g. "
                        "--joint-arg=--base-offset=-0.1,0,0 (MuJoCo's bases moved back)")  # fmt: skip
    return p


def picture(args, name: str) -> Path:
    """The path of the live picture ``name``: OUT/NAME.png on joint-sim, OUT/NAME-PLANT.png on
    another joint side (so that both can be kept side by side)."""
    return args.out / (f"{name}.png" if args.robot == "joint-sim" else f"{name}-{args.robot}.png")


def spawn_trainer(bin_dir: Path, work: Path) -> ss.Services:
    """skillspring-trainer on a free loopback port, answering (for --spawn: skillspring.spawn)."""
    try:
        return ss.spawn(bin_dir=bin_dir, work=work / "trainer")
    except ss.SpawnFailed as e:
        sys.exit(f"--spawn: {e}")


def synth(bin_dir: Path, task: str, arm: str, seed: int, out: Path, demos: int | None = None,
          orientation: bool = False) -> ss.Demos:  # fmt: skip
    """`skill synth --task TASK --arm ARM` into ``out``, read back. With ``orientation`` the
    hands' orientations ``q`` too, and the other-hand frame turned with the other hand's q: what
    a robot measures of its other wrist, and so what the live ``effector:N`` frame gives."""
    args = [str(bin_dir / "skill"), "synth", "--task", task, "--arm", arm, "--seed", str(seed), "-o", str(out)]
    if demos is not None:
        args += ["--demos", str(demos)]
    if orientation:
        args.append("--orientation")
    run = subprocess.run(args, capture_output=True, text=True, timeout=120)
    if run.returncode != 0:
        sys.exit(f"skill synth failed: {run.stderr.strip()}")
    return ss.load_demos(out)


def learn_and_plan(args, client: ss.Client, work: Path, task: str, components: int, demos: int | None = None,
                   **train) -> dict:  # fmt: skip
    """Each arm: synth (``demos`` demonstrations, default `skill synth`'s), add to the trainer's
    skill `paper-TASK-ARM` (with --connect, on top of what it holds), train with K, plan in the
    new situation from that situation's first hand position. Returns per arm the skill, its
    plan, the situation's demo and the frame names. With ``args.orientation`` (a task's own
    flag) the demos carry the hands' orientations."""
    out: dict = {}
    oriented = getattr(args, "orientation", False)
    for arm in ARMS:
        skill = f"paper-{task}-{arm}"
        made = synth(args.bin_dir, task, arm, args.seed, args.out / f"{task}-{arm}.demos.json", demos, oriented)
        new = synth(args.bin_dir, task, arm, args.situation_seed, work / f"{task}-{arm}.new.json", demos=1,
                    orientation=oriented)  # fmt: skip
        client.add_demos(skill, made)
        model = client.train(skill, components=components, progress=False, **train)
        situation = new.demos[0]
        # With orientation from the situation's first orientation too.
        q0 = situation.q[0] if oriented else None
        plan = client.reproduce(skill, situation.frames, situation.x[0], input=situation.input,
                                steps=len(situation.x), q0=q0)  # fmt: skip
        plan.save_npz(args.out / f"{task}-{arm}.plan.npz")
        print(f"{arm} arm: {len(made.demos)} demos, model v{model.version} K={model.components} "
              f"({model.iterations} EM iterations); plan of {len(plan.t)} steps")  # fmt: skip
        out[arm] = {"skill": skill, "plan": plan, "situation": situation, "names": made.frame_names}
    return out


def moving(frame, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A frame's A (n, D, D) and b (n, D) at every step, constant ones repeated."""
    A, b = np.asarray(frame.A), np.asarray(frame.b)
    return (A if A.ndim == 3 else np.repeat(A[None], n, axis=0)), (b if b.ndim == 2 else np.repeat(b[None], n, axis=0))


class Robot:
    """The joint side ``plant`` (skillspring.spawn's: joint-sim or mujoco) with two effectors
    and a skillspring-reproducer per arm (for --live), members of the trainer's zenoh network
    (skillspring.spawn: loopback, an iceoryx2 prefix of their own), each answering once
    started; stopped with SIGINT, the reproducers first (the joint side holds without
    commands), with ``extra`` more of its flags. The joint side writes its statistics to
    ``stats`` at exit."""

    def __init__(self, bin_dir: Path, work: Path, endpoint: str, name: str, plant: str = "joint-sim",
                 extra: tuple = ()):  # fmt: skip
        self.name, self.plant, self.extra = name, plant, list(extra)
        self.services = ss.Services(connect=endpoint, bin_dir=bin_dir, work=work / name)
        self.stats = self.services.work / "joint.stats.json"

    def _start(self, begin, *args, **kwargs) -> None:
        try:
            begin(*args, **kwargs)
        except ss.SpawnFailed as e:
            sys.exit(f"{self.name}: {e}")

    def start_joint_side(self, starts, wrists: list, record: Path | None = None) -> None:
        """``wrists``: per effector, its orientations (quaternions) at times (s) on the skill's
        clock, the first at 0; ``record``: where MuJoCo records its joint positions."""
        keys = [{"t": t, "effector": e, "orientation": list(q)} for e, w in enumerate(wrists) for t, q in w[1:]]
        script = self.services.work / "wrists.json"
        script.write_text(json.dumps(keys))
        extra = (["--record", str(record)] if record is not None else []) + self.extra
        # Without keyframes, no script: the wrists hold their start until a skill turns them.
        turns = ["--wrist", str(script), "--wrist-clock", "drive"] if keys else []
        self._start(self.services.start_robot, self.name,
                    *[a for w in wrists for a in ("--orientation", ",".join(f"{v:.9f}" for v in w[0][1]))],
                    *turns, "--pose-rate", str(POSE_RATE),
                    "--stats", str(self.stats), *extra, plant=self.plant,
                    effectors=len(starts), start=[[round(float(v), 6) for v in x] for x in starts])  # fmt: skip

    def start_arm(self, arm: str, skill: str, frames: dict, input_frame: str | None) -> None:
        """The arm's reproducer: it drives effector ``ARMS.index(arm)`` and starts by itself once
        its model is in and every frame is posed."""
        args = ["--autostart", *[a for name, source in frames.items() for a in ("--frame", f"{name}={source}")]]
        args += ["--input-frame", input_frame] if input_frame else []
        self._start(self.services.start_reproducer, self.name, skill, *args, effector=ARMS.index(arm),
                    name=f"reproducer-{arm}")  # fmt: skip

    def check(self) -> None:
        """Every process still runs; one that exited fails the run, with its log's end."""
        self._start(self.services.check)

    def stop(self) -> None:
        self.services.stop()

    def statistics(self) -> dict:
        """The joint side's statistics, written at its exit (after :meth:`stop`)."""
        try:
            return json.loads(self.stats.read_text())
        except (OSError, ValueError) as e:
            sys.exit(f"{self.name}: the {self.plant} statistics ({self.stats}) are unreadable: {e}")


@dataclasses.dataclass
class Live:
    """One live run: per arm the hand's measured path, ``t`` (s) on the situation's clock (0 at
    the box's first pose, as ``plan.t - plan.t[0]``) and ``x`` (M, 3); ``push`` its span (s);
    ``plant`` its joint side; ``joint`` that side's figures (:func:`joint_figures`); ``A`` per
    arm the hand's measured rotation (its wrist's), (M, 3, 3), at the same times as ``x``;
    ``telemetry`` per arm its reproducer's telemetry while running, (M, 14): the hand's position
    x (3), its orientation q (4), the input (3: the box with a task input) and the orientation
    attractor q_attractor (4), NaN where a skill has none."""

    t: dict
    x: dict
    push: tuple | None = None
    plant: str = "joint-sim"
    joint: dict | None = None
    telemetry: dict | None = None
    A: dict = dataclasses.field(default_factory=dict)


def wait(what: str, check, timeout: float):
    """Polls ``check`` until it gives a truthy value, at most ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = check()
        if v:
            return v
        time.sleep(0.05)
    sys.exit(f"timed out waiting for {what}")


def run_live(args, client: ss.Client, work: Path, task: str, arms: dict, seconds: float, push=None,
             input_frame: str | None = None, name: str = "") -> Live:  # fmt: skip
    """Both arms live in the situation for ``seconds`` on its clock; ``push``: (t, arm, force
    (3,) N, duration s), a push of that hand at t. ``input_frame``: the frame whose position
    is a task-variable model's input. ``name`` tells runs apart (robot and iceoryx2 names)."""
    right = arms["right"]["situation"]
    n, dt = len(right.x), arms["right"]["plan"].t[1] - arms["right"]["plan"].t[0]
    box = moving(right.frames[FRAMES.index("box")], n)
    # Each hand's orientation in the situation: the other arm's other-hand frame, every
    # 1 / WRIST_RATE s, for joint-sim's wrists.
    every = max(1, round(1 / WRIST_RATE / dt))
    wrists = []
    for arm in ARMS:
        other = arms[ARMS[1 - ARMS.index(arm)]]["situation"]
        turns = moving(other.frames[FRAMES.index("other_hand")], n)[0]
        wrists.append([(k * dt, quaternion_of(turns[k].reshape(-1))) for k in range(0, n, every)])
    if getattr(args, "orientation", False):  # the skills turn the wrists, from the start on
        wrists = [w[:1] for w in wrists]
    A, b = (m[0] for m in moving(right.frames[FRAMES.index("torso")], n))
    torso = "fixed:" + ",".join(f"{v:.9f}" for v in (*b, *quaternion_of(A.reshape(-1))))
    plant = getattr(args, "robot", "joint-sim")
    extra = list(getattr(args, "joint_arg", ()))
    if plant == "mujoco" and task in MUJOCO_PLACEMENT and not any(a.startswith("--base-offset") for a in extra):
        extra = [f"--base-offset={MUJOCO_PLACEMENT[task]}", *extra]
    robot = Robot(args.bin_dir, work, client.endpoints[0], f"paper-{task}{name}", plant, extra)
    # MuJoCo's joint positions, for a render afterwards.
    record = args.out / f"{task}{'-push' if push else ''}-mujoco.record.jsonl" if plant == "mujoco" else None
    clock: dict = {}  # "start": UNIX ns of the box's first pose
    poses: dict = {arm: [] for arm in ARMS}

    def step(ns: int) -> int:
        """The situation's step at UNIX time ``ns`` (0 before the box's first pose)."""
        return min(max(int((ns - clock["start"]) / 1e9 / dt), 0), n - 1) if "start" in clock else 0

    def collect(arm: str):
        """The joint side's poses of ``arm``'s hand, kept."""
        return lambda pose: poses[arm].append((pose.captured_ns, pose.b, pose.a))

    ticks: dict = {arm: [] for arm in ARMS}

    def watch(m) -> None:
        """A running reproducer's telemetry, kept as x, q, input, q_attractor (NaN if none)."""
        kept = ticks[ARMS[m.effector]] if 0 <= m.effector < len(ARMS) else None
        if m.state == ss.ReproducerState.Running and kept is not None and len(kept) < 10**5:
            parts = [m.x, m.q, m.input, m.q_attractor]
            sized = [p if p is not None and len(p) == n else np.full(n, np.nan) for p, n in zip(parts, (3, 4, 3, 4))]
            kept.append(np.concatenate(sized))

    stop = threading.Event()

    def stream_box() -> None:
        """The situation's box at its own rate, in real time (the last pose once it ends)."""
        clock["start"] = time.time_ns()
        while not stop.is_set():
            k = step(time.time_ns())
            for arm in ARMS:
                client.publish_frame(arms[arm]["skill"], "box", box[0][k], box[1][k])
            stop.wait(dt)

    streamer = threading.Thread(target=stream_box, daemon=True)
    subscriptions = []
    pushed = None
    try:
        robot.start_joint_side([arms[arm]["situation"].x[0] for arm in ARMS], wrists, record)
        subscriptions = [client.effector_poses(robot.name, e, callback=collect(arm)) for e, arm in enumerate(ARMS)]
        subscriptions.append(client.telemetry(robot.name, callback=watch))
        wait(f"{plant}'s effector poses", lambda: robot.check() or all(poses.values()), 20)
        for e, arm in enumerate(ARMS):
            frames = {"box": "stream", "torso": torso, "other_hand": f"effector:{1 - e}"}
            robot.start_arm(arm, arms[arm]["skill"], frames, input_frame)
        control = client.reproducer(robot.name)

        def ready() -> bool:
            # Started, with the model, waiting for the box only.
            robot.check()
            try:
                states = {s.skill: s for s in control.statuses(timeout=1)}
            except ss.NoReply:
                return False
            return all(
                arms[arm]["skill"] in states and states[arms[arm]["skill"]].state == ss.ReproducerState.WaitingForFrames
                for arm in ARMS
            )

        wait("both arms' reproducers to take their models", ready, 30)
        streamer.start()
        deadline = time.monotonic() + seconds + 10
        while True:
            robot.check()
            if time.monotonic() > deadline:
                sys.exit("the live run did not end on time")
            if "start" not in clock:
                time.sleep(0.01)
                continue
            t = (time.time_ns() - clock["start"]) / 1e9
            if t >= seconds:
                break
            if push and pushed is None and t >= push[0]:
                client.push(robot.name, push[2], push[3], effector=ARMS.index(push[1]))
                pushed = (t, t + push[3])
            time.sleep(0.005)
        states = {s.skill: s for s in control.statuses()}
        for arm in ARMS:
            s = states.get(arms[arm]["skill"])
            if s is None or s.state not in (ss.ReproducerState.Running, ss.ReproducerState.Done):
                sys.exit(f"the {arm} arm did not run: {s}")
    finally:
        stop.set()
        if streamer.is_alive():
            streamer.join()
        for sub in subscriptions:
            sub.close()
        robot.stop()
    live = Live({}, {}, pushed, plant, telemetry={arm: np.array(ticks[arm]).reshape(-1, 14) for arm in ARMS})
    for arm in ARMS:
        ns = np.array([c for c, *_ in poses[arm]])
        keep = (ns >= clock["start"]) & (ns <= clock["start"] + seconds * 1e9)
        live.t[arm] = (ns[keep] - clock["start"]) / 1e9
        live.x[arm] = np.array([x for _, x, _ in poses[arm]])[keep]
        live.A[arm] = np.array([a for *_, a in poses[arm]]).reshape(-1, 3, 3)[keep]
    live.joint = joint_figures(robot.statistics(), plant)
    if record is not None:
        print(f"{plant}: joint positions recorded in {record}" if record.is_file() else f"{plant} wrote no {record}")
    return live


def joint_figures(stats: dict, plant: str) -> dict:
    """What a live run's joint side says of its limits, from its statistics: the periods it
    clamped by each limit (``limited``, the whole robot's), the commands it refused, and
    MuJoCo's own figures: per arm (``arms``) the largest |torque| / limit, the smallest
    joint-limit margin, the periods it clamped by each limit, ...; the hands' closest approach;
    a fault that held both arms. Printed."""
    out = {
        "plant": plant,
        "limited": {"periods": stats.get("limited_periods"), **{k: stats.get(f"limited_{k}") for k in LIMITS}},
        "rejected_commands": stats.get("rejected_commands"),
    }
    limited = out["limited"]
    print(f"{PLANT_LABELS[plant]}: {limited['periods']} periods clamped by a limit ("
          + ", ".join(f"{k.replace('_', ' ')} {limited[k]}" for k in LIMITS if limited[k] is not None)
          + f"), {out['rejected_commands']} commands refused")  # fmt: skip
    # MuJoCo's own: the hands' closest approach, a fault that held both arms, each arm's figures
    # (in effector order: the right arm's, then the left's).
    if "min_hand_distance_m" in stats:
        out["min_hand_distance_m"] = stats["min_hand_distance_m"]
        print(f"{PLANT_LABELS[plant]}: the hands came within {_figure(stats['min_hand_distance_m'] * 1000, '.1f')} mm")
    if "plant_fault" in stats:
        out["plant_fault"] = stats["plant_fault"]
        print(f"{PLANT_LABELS[plant]}: both arms held after a fault: {stats['plant_fault']}")
    if stats.get("arms") is not None:
        out["arms"] = dict(zip(ARMS, stats["arms"]))
        for arm, f in out["arms"].items():
            clamped = ", ".join(f"{k.replace('_', ' ')} {f[f'limited_{k}']}" for k in LIMITS if f.get(f"limited_{k}"))
            print(f"{arm} arm on {PLANT_LABELS[plant]}: largest |torque| / limit {_figure(f.get('max_torque_ratio'))}, "
                  f"smallest joint-limit margin {_figure(f.get('min_joint_limit_margin_rad'))} rad, "
                  f"largest torque rate {_figure(f.get('max_torque_rate'), '.0f')} Nm/s; "
                  f"periods clamped: {clamped or 'none'}; periods with a joint damped for its speed "
                  f"{f.get('velocity_damped', 0)}")  # fmt: skip
    return out


def box_path(situation: ss.Demo) -> np.ndarray:
    """The box frame's origin at every step, (N, 3)."""
    return moving(situation.frames[FRAMES.index("box")], len(situation.x))[1]


def figure(task: str, arms: dict, out: Path, per_axis: bool = False, marks=None) -> Path:
    """The Fig. 5 panel: trails (left) and relevance timelines per arm (right: one row per arm,
    one column per world axis with ``per_axis``). ``marks``: (t0, t1, label) spans to shade."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skillspring.plot import ticks_3d

    cols = 3 if per_axis else 1
    fig = plt.figure(figsize=(5 + 3.2 * cols, 6.5), constrained_layout=True)
    # An empty column after the 3-D view: constrained layout leaves its z label no room.
    grid = fig.add_gridspec(2, 2 + cols, width_ratios=[1.6, 0.1] + [1] * cols)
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
    ticks_3d(ax, bins=3)  # clapping barely moves in z: its default ticks run into each other
    ax.set_xlabel("x (m)", labelpad=10)  # off the tick labels
    ax.set_ylabel("y (m)", labelpad=14)
    ax.set_zlabel("z (m)")
    ax.set_title(f"{task}: hands and box, dark to bright")
    ax.legend(loc="upper left", markerscale=4)
    for row, arm in enumerate(ARMS):
        plan = arms[arm]["plan"]
        for c in range(cols):
            rax = fig.add_subplot(grid[row, 2 + c])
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
            if row == 0 and c == cols - 1:  # beside the axes: inside, it hides a curve wherever it is
                rax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    path = out / f"{task}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def at(t: np.ndarray, tp: np.ndarray, xp: np.ndarray) -> np.ndarray:
    """``xp`` (N, D) sampled at ``tp``, linearly interpolated at ``t``, (M, D)."""
    return np.stack([np.interp(t, tp, xp[:, d]) for d in range(xp.shape[1])], axis=1)


def millimetres(d: np.ndarray) -> dict:
    """Median and max of distances (m), in mm."""
    return {"median": float(np.median(d) * 1000), "max": float(d.max() * 1000)}


def to_plan(arms: dict, live: Live, arm: str) -> np.ndarray:
    """The live hand's distance (m) to its plan at the same time on the situation's clock."""
    plan = arms[arm]["plan"]
    return np.linalg.norm(live.x[arm] - at(live.t[arm], plan.t - plan.t[0], plan.x), axis=1)


def _figure(v, spec: str = ".3f") -> str:
    """A number of the statistics as printed (``-`` if it is missing)."""
    return "-" if v is None else format(v, spec) if isinstance(v, (int, float)) else str(v)


def live_figure(path: Path, arms: dict, live: Live, marks=None) -> Path:
    """Each arm's live hand (measured by its joint side) against its plan, per world axis over
    the situation's clock; ``marks``: (t0, t1, label) spans to shade, and the run's push."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # The run's push in red, the other spans grey.
    spans = [(t0, t1, label, "0.9") for t0, t1, label in marks or []]
    spans += [(*live.push, "push", "#f4cccc")] if live.push else []

    fig, axes = plt.subplots(2, 3, figsize=(11, 5.5), sharex=True, constrained_layout=True)
    for row, arm in enumerate(ARMS):
        plan = arms[arm]["plan"]
        for d, ax in enumerate(axes[row]):
            ax.plot(plan.t - plan.t[0], plan.x[:, d], color="0.6", lw=3, label="plan")
            ax.plot(live.t[arm], live.x[arm][:, d], color="k", lw=1.2, label=f"live ({PLANT_LABELS[live.plant]})")
            for t0, t1, label, color in spans:
                ax.axvspan(t0, t1, color=color, zorder=0)
                if row == 0:
                    ax.text((t0 + t1) / 2, 1.01, label, ha="center", fontsize=7, transform=ax.get_xaxis_transform())
            # Above the spans' labels, when there are any.
            ax.set_title(f"{arm} hand, {'xyz'[d]}", fontsize=9, pad=14 if spans else 6)
            ax.set_ylabel(f"{'xyz'[d]} (m)")
            if row == 1:
                ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def follow_figures(arms: dict, live: Live) -> dict:
    """Per arm: the live samples and the hand's distance to its plan (mm), printed."""
    out = {}
    for arm in ARMS:
        d = to_plan(arms, live, arm)
        out[arm] = {"samples": len(d), "to_plan_mm": millimetres(d)}
        print(f"{arm} arm live ({PLANT_LABELS[live.plant]}): {len(d)} samples, {out[arm]['to_plan_mm']['median']:.1f} mm from its plan "
              f"(median; max {out[arm]['to_plan_mm']['max']:.1f} mm)")  # fmt: skip
    return out


def follow(task: str, args, arms: dict, run) -> tuple[dict, list]:
    """The default live experiment: one run to the plan's end and 1 s beyond (a time-driven
    skill holds its end), and how closely each hand follows its plan. Returns the figures by
    line label and the pictures."""
    plan = arms["right"]["plan"]
    live = run(plan.t[-1] - plan.t[0] + 1.0)
    lines = {f"{task} live": follow_figures(arms, live), f"{task} live joint side": live.joint}
    return lines, [live_figure(picture(args, f"{task}-live"), arms, live)]


def main(description: str, task: str, components: int, figures, argv=None, figure_options=None, live=follow,
         options=None, input_frame=None, **train) -> int:  # fmt: skip
    """One example from start to end: parse the flags, learn and plan both arms
    ([`learn_and_plan`]), ``figures(arms)`` (printing its lines, returning a dict), then the
    figures as one JSON line (the test reads it), the Fig. 5 panel and the picture written.
    ``figure_options(arms)`` gives the panel's options (``per_axis``, ``marks``). With --live,
    ``live(task, args, arms, run)`` then runs the live experiment, ``run(seconds, push=None)`` being
    one live run ([`run_live`]; ``input_frame`` for a task-variable model), and returns its
    figures by line label (each printed as one JSON line) and the pictures it wrote.
    ``options(p)`` adds the task's own flags and may return a check of the parsed ones (a
    message when they do not go together)."""
    p = parser(description)
    check = options(p) if options else None
    args = p.parse_args(argv)
    if check and (why := check(args)):
        p.error(why)
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f"skillspring-paper-{task}-"))
    trainer = spawn_trainer(args.bin_dir, work) if args.spawn else None
    try:
        # The trainer serves the reproducers their models during the live run.
        with ss.Client(trainer.endpoint if trainer else args.connect, timeout=30) as client:
            arms = learn_and_plan(args, client, work, task, components, **train)
            print(f"{task} figures: {json.dumps(figures(arms))}")
            paths = [figure(task, arms, args.out, **(figure_options(arms) if figure_options else {}))]
            if args.live:
                runs = itertools.count()

                def run(seconds: float, push=None) -> Live:
                    return run_live(args, client, work, task, arms, seconds, push, input_frame, str(next(runs)))

                lines, pictures = live(task, args, arms, run)
                for label, values in lines.items():
                    print(f"{label}: {json.dumps(values)}")
                paths += pictures
    finally:
        if trainer:
            trainer.stop()
        shutil.rmtree(work, ignore_errors=True)
    for path in paths:
        print(f"wrote {path}")
    return 0
