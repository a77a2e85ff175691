"""Recording demonstrations from live sources, end to end with the real processes on loopback:
`skill record` from a ROS 2 topic (messages serialized by rosbags, an independent ROS 2
serializer, on rmw_zenoh's key with its attachment: ``tests/python/ros2_publish.py``), a
reproducer following a frame streamed on a ROS 2 topic, kinesthetic teaching in joint-sim's
teach mode (``robot:`` source), and an MCAP log replayed into a second recording."""

from __future__ import annotations

import importlib.util
import json
import os
import pty
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import BIN, REPO, Service, wait_until

import skillspring as ss

PUBLISHER = REPO / "tests" / "python" / "ros2_publish.py"


def ros2_publish():
    """The stand-in ROS 2 node, as a module (its message builders and its key)."""
    spec = importlib.util.spec_from_file_location("ros2_publish", PUBLISHER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def skill(*args, timeout=60):
    """Runs `skill` (bounded); returns the completed process, its stderr shown on failure."""
    p = subprocess.run([str(BIN / "skill"), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"skill {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr[-3000:]}"
    return p


def start_skill(*args, log: Path, stdin=None):
    return subprocess.Popen([str(BIN / "skill"), *map(str, args)], stdin=stdin, stdout=subprocess.DEVNULL,
                            stderr=open(log, "wb"))  # fmt: skip


def publish(endpoint: str, out: Path, *extra: str, seconds: float = 2.0):
    """The rosbags publisher as a process: waits for the recorder's subscriber, then publishes."""
    return subprocess.Popen([sys.executable, str(PUBLISHER), "--connect", endpoint, "--seconds", str(seconds),
                             "--wait-subscriber", "15", "--out", str(out), *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip


def finished(proc, what: str, timeout: float = 60):
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{what} did not finish within {timeout} s")
    assert proc.returncode == 0, f"{what} exited with {proc.returncode}"


def interpolate(stamps: np.ndarray, positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(at, stamps, positions[:, r]) for r in range(3)], axis=1)


def against_published(demo_x: np.ndarray, rate: float, samples: list[dict]) -> float:
    """The largest distance (m) between the recorded demo and the published path read at the
    demo's ticks: the first tick is the first published sample the recorder kept (found by its
    position), the next ones every 1/rate s after it, read between the published samples."""
    stamps = np.array([s["stamp_ns"] for s in samples], dtype=np.float64)
    positions = np.array([s["position"] for s in samples])
    first = int(np.argmin(np.linalg.norm(positions - demo_x[0], axis=1)))
    assert np.linalg.norm(positions[first] - demo_x[0]) < 1e-9, "the demo does not start on a published sample"
    ticks = stamps[first] + np.arange(len(demo_x)) * 1e9 / rate
    assert ticks[-1] <= stamps[-1], "the demo runs past the last published sample"
    return float(np.max(np.linalg.norm(demo_x - interpolate(stamps, positions, ticks), axis=1)))


@pytest.mark.parametrize("tf_child", [None, "right_hand"])
def test_a_ros2_pose_stream_is_recorded_into_a_demo_within_1_mm(trainer, tmp_path, tf_child):
    """Recorded until the publisher is done, however slowly it starts: PoseStamped ends the
    recording by Enter in a terminal (a pseudo-terminal here), TFMessage by Ctrl-C (SIGINT),
    which keeps the demo."""
    published, demos = tmp_path / "published.json", tmp_path / "hand.demos.json"
    extra = ["--topic", "/mocap/hand", "--rate", "100", "--path", "circle"]
    source = "ros2:/mocap/hand"
    if tf_child:
        extra += ["--tf", tf_child]
        source += f"#{tf_child}"
    args = ["record", "--hand", source, "--frame", "table=fixed:0.4,0,0.3", "--rate", "100", "-o", demos,
            "--connect", trainer.endpoint]  # fmt: skip
    terminal = None
    if tf_child:
        recorder = start_skill(*args, "--seconds", "60", log=tmp_path / "record.log")
    else:
        terminal, tty = pty.openpty()
        recorder = start_skill(*args, log=tmp_path / "record.log", stdin=tty)
        os.close(tty)
    publisher = publish(trainer.endpoint, published, *extra)
    finished(publisher, "the ROS 2 publisher")
    time.sleep(0.3)  # the last samples in flight
    if terminal is None:
        recorder.send_signal(signal.SIGINT)
    else:
        os.write(terminal, b"\n")
    finished(recorder, "skill record")
    if terminal is not None:
        os.close(terminal)
    log = (tmp_path / "record.log").read_text()
    pub = json.loads(published.read_text())
    assert pub["matched_subscriber"], "the recorder's subscription was never matched"
    file = json.loads(demos.read_text())
    assert file["frames"] == ["table"] and abs(file["dt"] - 0.01) < 1e-15
    (demo,) = file["demos"]
    x = np.array(demo["x"])
    error = against_published(x, 100.0, pub["samples"])
    span = len(x) / 100.0
    print(f"ROS 2 {'TFMessage' if tf_child else 'PoseStamped'}: {len(pub['samples'])} published, "
          f"demo of {len(x)} samples ({span:.2f} s), max distance to the published path {error * 1000:.4f} mm")  # fmt: skip
    assert error < 1e-3, f"the demo is {error * 1000:.3f} mm from the published path"
    # Nearly all of the 2 s published is in the demo (the clock starts at the first sample).
    assert len(x) >= 180, f"{len(x)} samples of 200 published:\n{log}"
    assert demo["frames"][0]["b"] == [0.4, 0.0, 0.3]
    assert "ros2:/mocap/hand" in log and "Hz" in log, log
    ending = "interrupted (the demo is kept)" if tf_child else "recording stopped"
    assert ending in log, log


class StillGoal:
    """A ROS 2 node publishing one still PoseStamped (rosbags) on rmw_zenoh's key with its
    attachment, once per :meth:`put`."""

    def __init__(self, endpoint: str, topic: str, position, quaternion):
        import zenoh

        node = ros2_publish()
        self.messages = node.Messages()
        self.position, self.quaternion = list(position), list(quaternion)
        ros_type = "geometry_msgs/msg/PoseStamped"
        key = f"0/{node.topic_chunks(topic)}/{node.TYPES[ros_type]}/{self.messages.store.hash_rihs01(ros_type)}"
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(config)
        self.publisher = self.session.declare_publisher(key)
        self.attachment, self.gid = node.rmw_attachment, os.urandom(node.GID_LEN)
        self.sent = 0

    def put(self):
        stamp = time.time_ns()
        payload = self.messages.pose_stamped(stamp, "world", self.position, self.quaternion)
        self.sent += 1
        self.publisher.put(payload, attachment=self.attachment(self.sent, stamp, self.gid))

    def close(self):
        self.publisher.undeclare()
        self.session.close()


def test_a_reproducer_follows_a_frame_streamed_on_a_ros2_topic(trainer, tmp_path):
    demos = tmp_path / "reach.demos.json"
    skill("synth", "--dim", "3", "--demos", "5", "--no-distractor", "--seed", "8", "-o", demos)
    with ss.Client(trainer.endpoint) as c:
        c.add_demos("rosreach", ss.load_demos(demos))
        model = c.train("rosreach", components=4, progress=False)
    start = np.array([0.02, -0.03, 0.01])
    goal = np.array([0.55, 0.25, 0.1])
    q = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    robot, iox = "rosarm", f"ssros{os.getpid()}_"
    joint = Service("skillspring-joint-sim", ["--robot", robot, "--iox-prefix", iox, "--start", ",".join(map(str, start)),
                    "--connect", trainer.endpoint], tmp_path / "joint.log")  # fmt: skip
    repro = Service("skillspring-reproducer", ["--robot", robot, "--skill", "rosreach", "--iox-prefix", iox,
                    "--frame", "start=fixed:" + ",".join(map(str, start)), "--frame", "goal=ros2:/lab/box",
                    "--connect", trainer.endpoint], tmp_path / "reproducer.log")  # fmt: skip
    node = None
    try:
        with ss.Client(trainer.endpoint, timeout=5) as c:
            control = c.reproducer(robot)
            wait_until(lambda: control.status().model_version > 0, 20, "the reproducer has no model")
            control.reset()
            started = control.start()
            # No pose on the ROS 2 topic yet: the streamed frame holds the robot.
            assert started.state is ss.ReproducerState.WaitingForFrames, started.state
            node = StillGoal(trainer.endpoint, "/lab/box", goal, q)
            duration = model.steps * model.dt
            # The goal sent once per telemetry sample (100 Hz, in every state), bounded: 90 s.
            with c.telemetry(robot) as telemetry:
                last, done, deadline = None, 0, time.monotonic() + 90
                for sample in telemetry:
                    node.put()
                    last = sample
                    done += sample.state is ss.ReproducerState.Done
                    if done > 100 or time.monotonic() > deadline:
                        break
            gap = np.linalg.norm(last.x - goal)
            print(f"ROS 2 frame: {node.sent} goal poses sent, the hand ends {gap * 1000:.2f} mm from the goal "
                  f"(motion {duration:.2f} s)")  # fmt: skip
            assert gap < 0.02, f"the hand is {gap:.4f} m from the ROS 2 goal"
            assert last.stale_frames == 0
    finally:
        if node:
            node.close()
        codes = (repro.stop(), joint.stop())
    assert codes == (0, 0), f"exit codes {codes}\n{repro.log_text()[-2000:]}\n{joint.log_text()[-2000:]}"


def test_a_session_logged_to_mcap_and_replayed_records_the_same_demo(trainer, tmp_path):
    published, raw = tmp_path / "published.json", tmp_path / "raw.mcap"
    first, second = tmp_path / "first.demos.json", tmp_path / "second.demos.json"
    recorder = start_skill("record", "--hand", "ros2:/mocap/hand", "--seconds", "4", "-o", first, "--mcap", raw,
                           "--connect", trainer.endpoint, log=tmp_path / "record1.log")  # fmt: skip
    finished(publish(trainer.endpoint, published, "--topic", "/mocap/hand", "--path", "circle"), "the publisher")
    finished(recorder, "skill record --mcap")
    assert raw.stat().st_size > 0
    recorder = start_skill("record", "--hand", "ros2:/mocap/hand", "--seconds", "5", "-o", second,
                           "--connect", trainer.endpoint, log=tmp_path / "record2.log")  # fmt: skip
    # The replay must start once the second recorder listens: its subscription is declared at
    # once, and the log's first sample is then sent at once (bounded wait for the line).
    wait_until(lambda: "recording" in (tmp_path / "record2.log").read_text(), 10, "the second recorder did not start")
    time.sleep(0.5)
    replay = skill("replay", raw, "--connect", trainer.endpoint, timeout=30)
    finished(recorder, "the second skill record")
    a = np.array(json.loads(first.read_text())["demos"][0]["x"])
    b = np.array(json.loads(second.read_text())["demos"][0]["x"])
    n = min(len(a), len(b))
    diff = float(np.max(np.linalg.norm(a[:n] - b[:n], axis=1)))
    print(f"MCAP: first demo {len(a)} samples, replayed demo {len(b)}, max distance {diff * 1000:.6f} mm; "
          f"replay said: {replay.stderr.strip().splitlines()[-1] if replay.stderr.strip() else replay.stdout.strip()}")  # fmt: skip
    assert abs(len(a) - len(b)) <= 1, (len(a), len(b))
    assert diff < 1e-3, f"the replayed demo is {diff * 1000:.3f} mm from the first"


def test_kinesthetic_teaching_is_recorded_from_the_robots_effector_poses(trainer, tmp_path):
    """joint-sim in teach mode: commands ignored, scripted pushes move the hand (as a person
    would), its effector poses published at 100 Hz; `skill record --hand robot:ROBOT/0` turns
    them into a demo that matches the poses the test itself received, within 1 mm."""
    import zenoh

    robot, iox = "teacharm", f"ssteach{os.getpid()}_"
    script = tmp_path / "teach.json"
    # A push along +x then one along +y, from 1.5 s (the recorder has started by then).
    script.write_text(json.dumps([{"t": 1.5, "effector": 0, "force": [3.0, 0, 0], "duration": 0.3},
                                  {"t": 2.0, "effector": 0, "force": [0, 2.0, 0], "duration": 0.3}]))  # fmt: skip
    received = []
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([trainer.endpoint]))
    with zenoh.open(config) as session:
        key = ss.Keys().effector_pose(robot, 0)

        def keep(sample):
            pose = ss.wire.decode(ss.wire.FramePose, str(sample.encoding), bytes(sample.payload.to_bytes()))
            received.append((pose.captured_ns, np.asarray(pose.b, dtype=float)))

        subscriber = session.declare_subscriber(key, keep)
        joint = Service("skillspring-joint-sim", ["--robot", robot, "--iox-prefix", iox, "--teach", "--teach-damping",
                        "5", "--pose-rate", "100", "--start", "0.1,0.2,0.3", "--script", str(script),
                        "--connect", trainer.endpoint], tmp_path / "joint.log")  # fmt: skip
        try:
            demos = tmp_path / "taught.demos.json"
            skill("record", "--hand", f"robot:{robot}/0", "--frame", "goal=fixed:0.5,0.3,0.3", "--seconds", "3.5",
                  "-o", demos, "--connect", trainer.endpoint, timeout=30)  # fmt: skip
        finally:
            code = joint.stop()
            subscriber.undeclare()
    assert code == 0, joint.log_text()[-2000:]
    x = np.array(json.loads(demos.read_text())["demos"][0]["x"])
    stamps = np.array([t for t, _ in received], dtype=np.float64)
    positions = np.array([b for _, b in received])
    order = np.argsort(stamps)
    samples = [{"stamp_ns": stamps[i], "position": positions[i]} for i in order]
    error = against_published(x, 100.0, samples)
    moved = np.linalg.norm(x[-1] - x[0])
    print(f"teaching: {len(received)} poses seen by the test, demo of {len(x)} samples, the hand moved "
          f"{moved * 100:.1f} cm, max distance to the published poses {error * 1000:.4f} mm")  # fmt: skip
    assert moved > 0.05, f"the taught motion moved the hand {moved:.3f} m"
    assert error < 1e-3, f"the demo is {error * 1000:.3f} mm from the published poses"
