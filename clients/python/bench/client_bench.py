"""Round-trip times of the Python client against a trainer it starts on loopback.

    python clients/python/bench/client_bench.py [--repeat 50] [--bin-dir target/release]

Prints one JSON object: median and 90th percentile (ms) of add_demo (a 200-sample 3-D demo,
acknowledged after the trainer's fsync), demos, model, and reproduce of 200 and 2000 steps
(the latter with 10 stochastic samples), each call repeated --repeat times.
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

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO / "clients" / "python" / "examples"))
from reach import make_demos  # noqa: E402


def timed(f, repeat: int) -> dict:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(float(np.median(times)), 3), "p90_ms": round(float(np.percentile(times, 90)), 3)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=50)
    p.add_argument("--bin-dir", type=Path, default=REPO / "target" / "release")
    args = p.parse_args()
    work = Path(tempfile.mkdtemp(prefix="skillspring-bench-"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    trainer = subprocess.Popen([str(args.bin_dir / "skillspring-trainer"), "--listen", endpoint, "--data-dir", str(work / "data")],
                               stderr=open(work / "trainer.log", "wb"))  # fmt: skip
    try:
        with ss.Client(endpoint) as c:
            deadline = time.monotonic() + 20
            while True:
                try:
                    c.demos("probe")
                except ss.NotFound:
                    break
                except ss.NoReply:
                    if time.monotonic() > deadline:
                        sys.exit("the trainer did not start")
            demos = make_demos(np.random.default_rng(1))
            d0 = demos.demos[0]
            frames = dict(zip(demos.frame_names, d0.frames))
            c.add_demos("bench", demos)
            c.train("bench", components=5, progress=False)
            situation = [(np.eye(3), np.zeros(3)), (np.eye(3), np.array([0.6, 0.1, 0.2]))]
            out = {
                "repeat": args.repeat,
                "add_demo_200x3": timed(lambda: c.add_demo("bench-add", d0.x, frames=frames, dt=demos.dt), args.repeat),
                "demos": timed(lambda: c.demos("bench"), args.repeat),
                "model_K5": timed(lambda: c.model("bench"), args.repeat),
                "reproduce_200": timed(lambda: c.reproduce("bench", situation, np.zeros(3), steps=200), args.repeat),
                "reproduce_2000_samples10": timed(
                    lambda: c.reproduce("bench", situation, np.zeros(3), steps=2000, samples=10), max(3, args.repeat // 5)
                ),
            }
            print(json.dumps(out, indent=1))
    finally:
        trainer.send_signal(signal.SIGTERM)
        trainer.wait(10)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
