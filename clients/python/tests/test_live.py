"""The live calls against a real robot setup on loopback: trainer, reproducer and joint-sim as
separate processes (iceoryx2 with a prefix of this test's own). Frames are streamed with
publish_frame, the reproducer is driven through its control object, telemetry is read as an
iterator and through a callback, the simulated hand is pushed, and the hand must end at the
goal the client streamed."""

from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest
from conftest import BIN, wait_until

import skillspring as ss

ROBOT = "pyarm"


@pytest.fixture(scope="module")
def robot(trainer, tmp_path_factory):
    """Demos of a 3-D reach trained on the trainer, then joint-sim and a reproducer following it."""
    dir = tmp_path_factory.mktemp("robot")
    demos = dir / "reach.demos.json"
    subprocess.run([str(BIN / "skill"), "synth", "--dim", "3", "--demos", "5", "--no-distractor", "--seed", "8", "-o", str(demos)],
                   check=True, capture_output=True)  # fmt: skip
    with ss.Client(trainer.endpoint) as c:
        c.add_demos("reach3", ss.load_demos(demos))
        model = c.train("reach3", components=4, progress=False)
    start = np.array([0.02, -0.03, 0.01])
    # joint-sim and a reproducer joining the trainer, on an iceoryx2 prefix of their own.
    services = ss.Services(connect=trainer.endpoint, bin_dir=BIN, work=dir)
    try:
        services.start_robot(ROBOT, start=start)
        services.start_reproducer(ROBOT, "reach3")
    except BaseException:
        services.stop()
        raise
    yield {"model": model, "start": start}
    codes = services.stop()
    logs = "\n".join(p.log_text(2000) for p in services.processes.values())
    assert set(codes.values()) == {0}, f"exit codes {codes}\n{logs}"


def goal_pose():
    """A goal the demos did not show: rotated about z and tilted."""
    q = np.array([0.05, 0.1, np.sin(0.35), np.cos(0.35)])
    return np.array([0.62, 0.28, 0.12]), q / np.linalg.norm(q)


class FrameStream:
    """Streams the start and goal frames at 50 Hz from a thread (bounded: at most 60 s)."""

    def __init__(self, client: ss.Client, start, goal):
        self.client, self.start, self.goal = client, start, goal
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        begun = time.monotonic()
        while not self.stop.is_set() and time.monotonic() - begun < 60:
            self.client.publish_frame("reach3", "start", b=self.start)
            position, quaternion = self.goal
            self.client.publish_frame("reach3", "goal", position=position, quaternion=quaternion)
            self.sent += 1
            self.stop.wait(0.02)

    def close(self):
        self.stop.set()
        self.thread.join()


def test_stream_frames_control_the_reproducer_and_watch_its_telemetry(trainer, robot):
    with ss.Client(trainer.endpoint, timeout=5) as c:
        control = c.reproducer(ROBOT)
        # The reproducer has the model (it fetched it at start) and waits for Start.
        status = wait_until(lambda: (s := control.status()).model_version > 0 and s, 20, "the reproducer has no model")
        assert (status.robot, status.skill, status.running) == (ROBOT, "reach3", False)
        # A model, no Start (no --autostart): Ready, holding the robot.
        assert status.state is ss.ReproducerState.Ready and not status.state.drives
        position, quaternion = goal_pose()
        stream = FrameStream(c, robot["start"], (position, quaternion))
        try:
            seen = []
            with c.telemetry(ROBOT, callback=seen.append):
                with c.telemetry(ROBOT) as telemetry:
                    first = telemetry.get(timeout=5)
                    assert first.x.shape == (3,) and first.attractor_cov.shape == (3, 3)
                    assert first.relevance.shape == (2,) and first.stiffness.shape == (3, 3)
                    assert isinstance(first.state, ss.ReproducerState)
                    reset = control.reset()
                    assert reset.t == 0.0 and reset.state is ss.ReproducerState.Stopped
                    started = control.start()
                    assert started.running
                    # Frames stream: running at once, or waiting for their first fresh poses.
                    assert started.state.name in ("WaitingForFrames", "Running"), started.state
                    duration = robot["model"].steps * robot["model"].dt
                    # Follow the motion to its end (Done: the clock stops at the end of the
                    # demonstrated time), then 1.5 s to settle (bounded by count).
                    last, done = first, 0
                    for sample in telemetry:
                        last = sample
                        done += sample.state is ss.ReproducerState.Done
                        if done > 150 or len(seen) > 5000:
                            break
                    assert done > 150, f"not Done within {len(seen)} samples: {last.state}, t = {last.t}"
                    assert last.t >= duration - 0.02, (last.t, duration)
            assert len(seen) > 50, f"the callback saw {len(seen)} telemetry samples"
            assert all(isinstance(s, ss.Telemetry) for s in seen[:10])
            gap = np.linalg.norm(last.x - position)
            print(f"live: the hand ends {gap * 1000:.2f} mm from the streamed goal; relevance {last.relevance.round(3)}")
            assert gap < 0.02, f"the hand is {gap:.4f} m from the goal"
            assert last.stale_frames == 0
            assert last.state is ss.ReproducerState.Done, last.state
            assert all(isinstance(s.state, ss.ReproducerState) for s in seen)
            # The same situation planned without the robot ends at the same place.
            plan = c.reproduce("reach3", [(np.eye(3), robot["start"]), ss.Frame.from_pose(position, quaternion)], robot["start"], steps=int(duration / robot["model"].dt) + 150)
            assert np.linalg.norm(plan.x[-1] - last.x) < 0.01

            # A push moves the hand; the springs bring it back.
            c.push(ROBOT, [0.0, 8.0, 0.0], 0.1)
            with c.telemetry(ROBOT) as telemetry:
                moved = max(np.linalg.norm(s.x - last.x) for s in telemetry.take(40, timeout=5))
                assert moved > 0.002, f"the push moved the hand by {moved * 1000:.2f} mm"
                time.sleep(1.5)
                back = telemetry.take(200, timeout=5)[-1]
            print(f"push: moved {moved * 1000:.1f} mm, back to {np.linalg.norm(back.x - position) * 1000:.2f} mm from the goal")
            assert np.linalg.norm(back.x - position) < 0.02

            # Control: pause, time scaling, reset, re-select; refusals are typed.
            paused = control.stop()
            assert not paused.running and paused.state is ss.ReproducerState.Stopped
            t_paused = control.status().t
            time.sleep(0.2)
            assert control.status().t == t_paused
            assert control.set_time_scale(0.5).time_scale == 0.5
            with pytest.raises(ss.BadRequest, match="time_scale must be in"):
                control.set_time_scale(1000)
            assert control.reset().t == 0.0
            assert control.select_skill("reach3").skill == "reach3"
            with pytest.raises(ss.InvalidInput):
                control.select_skill("bad name")
            with c.loop_stats(ROBOT) as stats:
                s = stats.get(timeout=5)
                assert s.ticks > 0 and s.latency_p50_us > 0
                print(f"loop: {s.ticks} ticks, latency p50 {s.latency_p50_us:.1f} us p99 {s.latency_p99_us:.1f} us")
        finally:
            stream.close()
        assert stream.sent > 10
        with pytest.raises(ss.NoReply):
            c.reproducer("no-such-robot").status(timeout=1)
        with pytest.raises(ss.NoReply):
            c.telemetry("no-such-robot").get(timeout=0.5)


def test_publish_frame_refuses_bad_poses(client):
    with pytest.raises(ss.InvalidInput, match="quaternion must have 4"):
        client.publish_frame("reach3", "goal", position=[0, 0, 0], quaternion=[0, 0, 1])
    with pytest.raises(ss.InvalidInput, match="zero length"):
        client.publish_frame("reach3", "goal", position=[0, 0, 0], quaternion=[0, 0, 0, 0])
    with pytest.raises(ss.InvalidInput, match="b holds NaN"):
        client.publish_frame("reach3", "goal", b=[0, np.nan, 0])
    with pytest.raises(ss.InvalidInput, match="A must be 3 x 3|A must have 3 columns"):
        client.publish_frame("reach3", "goal", A=np.eye(2), b=[0, 0, 0])
    with pytest.raises(ss.InvalidInput, match="either A and b, or position"):
        client.publish_frame("reach3", "goal", A=np.eye(3), position=[0, 0, 0])
    with pytest.raises(ss.InvalidInput, match="not a valid frame name"):
        client.publish_frame("reach3", "goal/x", b=[0, 0, 0])


def test_quaternion_rotation_is_a_rotation():
    q = np.array([0.1, -0.2, 0.3, 0.9])
    R = ss.rotation_from_quaternion(q)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    # 90 degrees about z maps x to y.
    Rz = ss.rotation_from_quaternion([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    assert np.allclose(Rz @ [1, 0, 0], [0, 1, 0])
