"""From demonstrations to a motion in a new situation, with skillspring from Python.

1. Generate eight demonstrations of reaching a goal object along its x axis from different
   starts (numpy), each with two candidate frames: the start and the goal.
2. Add them to the trainer and train a TP-GMM (progress bar of EM iterations).
3. Plan the skill in a situation no demo showed (the trainer computes it, as `skill reproduce`).
4. Run it live: stream the frames to the reproducer at 50 Hz, start it, push the simulated hand
   half-way, and record the telemetry of the 1 kHz loop.
5. Save the figures: paths with the GMM in the world frame, the attractor's covariance tube,
   the frame relevance over time, EM's log-likelihood, and the live run against the plan.

    python examples/reach.py --spawn --out figures/     # starts the services from target/release
    python examples/reach.py --connect tcp/HOST:7447 --robot arm --out figures/

With --spawn it starts skillspring-trainer, -joint-sim and -reproducer on free loopback ports
(skillspring.spawn; binaries from --bin-dir, default target/release of this repository) and
stops them at the end.
Otherwise a trainer must answer at --connect, and a reproducer of --robot follow --skill
(`skillspring-reproducer --robot arm --skill reach-example`), with a joint-control process.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

import skillspring as ss
import skillspring.plot as ssplot

REPO = Path(__file__).resolve().parents[3]
# The push of the live run: force (N) and duration (s), a bump upwards.
PUSH = ([0.0, 0.0, 10.0], 0.1)


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reach_demo(start: np.ndarray, goal_A: np.ndarray, goal_b: np.ndarray, n: int) -> np.ndarray:
    """A smooth reach from ``start`` arriving at ``goal_b`` along the goal's x axis: a quadratic
    Bezier curve through a point behind the goal, timed by a minimum-jerk profile. (N, 3)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    m = 10 * s**3 - 15 * s**4 + 6 * s**5
    behind = goal_b - 0.25 * goal_A[:, 0]
    return (1 - m) ** 2 * start + 2 * (1 - m) * m * behind + m**2 * goal_b


def make_demos(rng: np.random.Generator, count: int = 8, n: int = 200, dt: float = 0.01) -> ss.Demos:
    demos = []
    for _ in range(count):
        start = rng.uniform([-0.1, -0.1, 0.0], [0.1, 0.1, 0.1])
        goal_A = rot_z(rng.uniform(-0.8, 0.8))
        goal_b = rng.uniform([0.5, -0.3, 0.05], [0.8, 0.3, 0.3])
        x = reach_demo(start, goal_A, goal_b, n)
        demos.append(ss.Demo.checked(x, [(np.eye(3), start), (goal_A, goal_b)]))
    return ss.Demos(dt, ["start", "goal"], demos)


def wait_for(what: str, check, timeout: float):
    """Polls ``check`` until it gives a truthy value (bounded by ``timeout`` seconds), e.g. a
    reproducer that has fetched the newest model."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            v = check()
            if v:
                return v
        except (ss.NoReply, ss.NotFound):
            pass
        time.sleep(0.1)
    sys.exit(f"timed out waiting for {what}")


def stream_frames(client: ss.Client, skill: str, frames, stop: threading.Event) -> None:
    """Publishes the situation's frames at 50 Hz (as a motion-capture system would)."""
    (A0, b0), (A1, b1) = frames
    while not stop.wait(0.02):
        client.publish_frame(skill, "start", A0, b0)
        client.publish_frame(skill, "goal", A1, b1)


def run_pushed(client: ss.Client, control, robot: str, telemetry, push, push_at: float, settle: float):
    """Starts the skill (``control``: the robot's reproducers) and records its run from
    ``telemetry``: only what the loop did after Start (earlier samples are of the paused skill),
    the arm pushed (``push``: force in N, duration in s) at the first sample from the skill's
    time ``push_at`` on. In Done the loop goes on pulling the hand to the final attractor (on a
    busy machine the push can land late in the motion), so the run ends once the hand settles
    (under 0.5 mm over the last 20 samples) or ``settle`` s after Done; then Stop. The samples,
    and the push's skill time (None: the skill ended before it)."""
    control.reset()
    time.sleep(0.2)  # the reproducer has fresh frames before it moves
    control.start()
    live, pushed_at, done_at = [], None, None
    for seen, sample in enumerate(telemetry):
        if seen > 3000:  # 30 s of telemetry at most
            sys.exit("the reproducer did not run the skill to its end")
        if sample.t == 0.0:
            continue
        live.append(sample)
        if pushed_at is None and sample.t >= push_at:
            client.push(robot, *push)
            pushed_at = sample.t
        if done_at is None and sample.state == ss.ReproducerState.Done:  # the motion's end
            done_at = time.monotonic()
        settled = len(live) > 20 and np.linalg.norm(live[-1].x - live[-21].x) < 5e-4
        if done_at is not None and (settled or time.monotonic() - done_at > settle):
            break
    control.stop()
    return live, pushed_at


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default=ss.client.DEFAULT_ENDPOINT, help="the trainer's zenoh endpoint")
    p.add_argument("--skill", default="reach-example")
    p.add_argument("--robot", default="arm")
    p.add_argument("--spawn", action="store_true", help="start the services here (loopback) and stop them at the end")
    p.add_argument("--bin-dir", type=Path, default=REPO / "target" / "release")
    p.add_argument("--out", type=Path, default=Path("figures"), help="where the PNGs go")
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    rng = np.random.default_rng(args.seed)
    demos = make_demos(rng)
    ss.save_demos(args.out / "reach.demos.json", demos)
    # The new situation: a start and a goal pose no demonstration had.
    start = np.array([-0.05, 0.12, 0.04])
    situation = [(np.eye(3), start), (rot_z(0.55), np.array([0.66, -0.2, 0.18]))]

    # A trainer on a free loopback port, answering (the robot joins it once there is a model).
    services = _spawn(ss.spawn, bin_dir=args.bin_dir) if args.spawn else None
    try:
        endpoint = services.endpoint if services else args.connect
        with ss.Client(endpoint, timeout=10) as client:
            for d in demos.demos:
                client.add_demo(args.skill, d.x, frames=dict(zip(demos.frame_names, d.frames)), dt=demos.dt)
            # Five Gaussians for eight demos; with fewer demos than that per Gaussian, products
            # of poorly estimated covariances can place the attractor far from every demo.
            model = client.train(args.skill, components=5)
            print(f"model v{model.version}: K={model.components}, {model.iterations} EM iterations, "
                  f"log-likelihood {model.log_likelihood:.3f}")  # fmt: skip

            plan = client.reproduce(args.skill, situation, start, steps=300, samples=3, seed=1)
            plan.save_npz(args.out / "plan.npz")
            print(f"plan: ends {np.linalg.norm(plan.x[-1] - situation[1][1]) * 1000:.1f} mm from the new goal")

            if services:
                _spawn(services.start_robot, args.robot, start=start)
                _spawn(services.start_reproducer, args.robot, args.skill)
            control = client.reproducer(args.robot)
            wait_for("the reproducer's model", lambda: control.status().model_version >= model.version, 20)
            stop = threading.Event()
            streamer = threading.Thread(target=stream_frames, args=(client, args.skill, situation, stop), daemon=True)
            streamer.start()
            try:
                with client.telemetry(args.robot) as telemetry:
                    live, pushed_at = run_pushed(client, control, args.robot, telemetry, PUSH, push_at=1.0, settle=2.0)
            finally:
                stop.set()
                streamer.join()
            print(f"live: pushed at t = {pushed_at:.2f} s, {len(live)} telemetry samples; the hand ends "
                  f"{np.linalg.norm(live[-1].x - situation[1][1]) * 1000:.1f} mm from the goal")  # fmt: skip

        for path in figures(args.out, plan, model, demos, situation, live, pushed_at):
            print(f"wrote {path}")
    finally:
        if services:
            services.stop()
    return 0


def figures(out: Path, plan, model, demos, situation, live, pushed_at: float) -> list[Path]:
    """save_all's figures (the paths with their top and side views, the attractor, the
    relevance, EM) and the live run with the push marked (``pushed_at`` on the skill's clock)."""
    paths = ssplot.save_all(out, reproduction=plan, model=model, demos=demos, frames=situation)
    push = f"push: {np.linalg.norm(PUSH[0]):g} N up for {PUSH[1]:g} s"
    paths.append(ssplot.live(live, plan, out / "live.png", pushes=[(pushed_at, push)]))
    return paths


def _spawn(begin, *args, **kwargs):
    """``begin(*args, **kwargs)``, one of skillspring.spawn's; its failure ends the example."""
    try:
        return begin(*args, **kwargs)
    except ss.SpawnFailed as e:
        sys.exit(f"--spawn: {e}")


if __name__ == "__main__":
    sys.exit(main())
