"""The Python side of deploy/load.sh and deploy/soak.sh (run with .venv/bin/python).

    load_streams.py frames --connect EP --robot R --skill S --demos D.json --streams 16 --hz 120 --out F.json
    load_streams.py telemetry --connect EP --robot R --out F.json
    load_streams.py report --phase idle=DIR --phase loaded=DIR [--p99-target-us X --missed-target-percent Y]

`frames` publishes FramePose streams with the client's publish_frame (streams --first to
--first + --count - 1 of the list), all in one loop on absolute deadlines: the skill's own frames (demo 0's poses of D.json, the goal wobbling as from
motion capture) first, the rest on other skills' frame keys (`load<i>/<frame>`, which the
reproducer receives and ignores); it also restarts the robot's skill (reset, start) every
--restart-every seconds, as `skill loop-bench` does. `telemetry` counts a robot's telemetry
samples. Both stop on SIGTERM or after --seconds and write what they did as JSON to --out.
`report` prints the loop's figures of each phase side by side (from the reproducer's and
joint-sim's exit statistics and the load's JSON files in each phase's directory).
"""

import argparse
import glob
import json
import math
import os
import signal
import sys
import threading
import time

STOP = threading.Event()


def _on_term(*_):
    STOP.set()


def _write(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f)
    os.replace(tmp, path)


def _client(connect: str):
    import skillspring as ss

    return ss.Client(connect, timeout=2)


def frames(a) -> int:
    import numpy as np
    import skillspring as ss

    with open(a.demos) as fh:
        demos = json.load(fh)
    names = list(demos["frames"])
    poses = [(np.array(f["A"], float), np.array(f["b"], float)) for f in demos["demos"][0]["frames"]]
    streams = [(a.skill, n, i) for i, n in enumerate(names)][: a.streams]
    k = 0
    while len(streams) < a.streams:  # other skills' frames: load0/goal, load1/goal, ... then start
        streams.append((f"load{k % 8}", names[(1 + k // 8) % len(names)], (1 + k // 8) % len(names)))
        k += 1
    streams = streams[a.first : a.first + (a.count or len(streams))]
    counts = [0] * len(streams)
    restarts = {"ok": 0, "failed": 0}
    with _client(a.connect) as c:
        arm = c.reproducer(a.robot)

        def restarter():
            while not STOP.wait(a.restart_every):
                try:
                    arm.reset(timeout=1)
                    arm.start(timeout=1)
                    restarts["ok"] += 1
                except ss.SkillspringError:
                    restarts["failed"] += 1  # e.g. NoReply before the reproducer is up

        if a.restart_every > 0:
            threading.Thread(target=restarter, daemon=True).start()
        period = 1.0 / a.hz
        begun = time.monotonic()
        deadline = begun + a.seconds
        cycles = late = resyncs = 0
        worst_lag = 0.0
        next_at = begun
        while not STOP.is_set() and time.monotonic() < deadline:
            wobble = 0.02 * math.sin(2.0 * (time.monotonic() - begun))
            for i, (skill, name, f) in enumerate(streams):
                A, b = poses[f]
                if name == "goal":
                    b = b + np.array([0.0, wobble, 0.0])
                c.publish_frame(skill, name, A=A, b=b)
                counts[i] += 1
            cycles += 1
            next_at += period
            lag = time.monotonic() - next_at
            worst_lag = max(worst_lag, lag)
            if lag > 0:
                late += 1
                if lag > 5 * period:  # far behind: start again from now rather than burst
                    next_at = time.monotonic()
                    resyncs += 1
            else:
                STOP.wait(-lag)
        elapsed = time.monotonic() - begun
    STOP.set()
    rates = [n / elapsed for n in counts]
    _write(a.out, {
        "streams": len(streams), "hz": a.hz, "seconds": elapsed, "cycles": cycles,
        "late_cycles": late, "resyncs": resyncs, "worst_lag_ms": 1e3 * worst_lag,
        "rate_min_hz": min(rates), "rate_mean_hz": sum(rates) / len(rates), "rate_max_hz": max(rates),
        "own_streams": sum(1 for s in streams if s[0] == a.skill),
        "keys": [f"{s}/{n}" for s, n, _ in streams], "restarts": restarts,
    })  # fmt: skip
    return 0


def telemetry(a) -> int:
    got = {"n": 0, "first": None, "last": None, "stale": 0, "states": {}}
    lock = threading.Lock()

    def on_sample(s):
        now = time.monotonic()
        with lock:
            got["n"] += 1
            got["first"] = got["first"] or now
            got["last"] = now
            got["stale"] += s.stale_frames != 0
            name = getattr(s.state, "name", str(s.state))
            got["states"][name] = got["states"].get(name, 0) + 1

    with _client(a.connect) as c:
        sub = c.telemetry(a.robot, callback=on_sample)
        STOP.wait(a.seconds)
        sub.close()
    with lock:
        span = (got["last"] - got["first"]) if got["n"] > 1 else 0.0
        rate = (got["n"] - 1) / span if span > 0 else 0.0
        _write(a.out, {"samples": got["n"], "span_s": span, "rate_hz": rate,
                       "stale_samples": got["stale"], "states": got["states"]})  # fmt: skip
    return 0


def _load(path: str):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _phase(d: str) -> dict:
    r, j = _load(os.path.join(d, "reproducer.stats.json")), _load(os.path.join(d, "joint-sim.stats.json"))
    if r is None or j is None:
        raise SystemExit(f"report: {d}: the reproducer's or joint-sim's statistics are missing")
    after, missed = j.get("periods_after_attach") or 0, j.get("missed_after_attach") or 0
    out = {
        "ticks": r["ticks"], "seconds": j["seconds"],
        "p50": r["latency_p50_us"], "p99": r["latency_p99_us"], "p999": r["latency_p999_us"],
        "max": r["latency_max_us"], "late": r["late_ticks"],
        "missed_after": missed, "after": after, "missed_pct": 100.0 * missed / after if after else float("nan"),
        "missed_all": j["missed_commands"], "tick_p50": r["tick_p50_us"], "tick_p99": r["tick_p99_us"],
        "wake_p99": j["lateness_us"]["p99"], "wake_max": j["lateness_us"]["max"], "skipped": j["skipped_periods"], "periods": j["periods"],
    }  # fmt: skip
    out["frames"] = [f for f in map(_load, sorted(glob.glob(os.path.join(d, "frames-*.json")))) if f]
    out["telemetry"] = [t for t in map(_load, sorted(glob.glob(os.path.join(d, "telemetry-*.json")))) if t]
    ok = fail = 0
    for p in glob.glob(os.path.join(d, "train-*.log")):
        with open(p) as fh:
            for line in fh:
                ok += line.startswith("ok ")
                fail += line.startswith("fail ")
    out["trainings"], out["training_failures"] = ok, fail
    return out


def report(a) -> int:
    phases = [(p.split("=", 1)[0], _phase(p.split("=", 1)[1])) for p in a.phase]
    names = [n for n, _ in phases]
    rows = [
        ("ticks (commands sent)", lambda p: f"{p['ticks']} in {p['seconds']:.1f} s"),
        ("latency p50 (us)", lambda p: f"{p['p50']:.1f}"),
        ("latency p99 (us)", lambda p: f"{p['p99']:.1f}"),
        ("latency p99.9 (us)", lambda p: f"{p['p999']:.1f}"),
        ("latency max (us)", lambda p: f"{p['max']:.0f}"),
        ("commands > 1 ms after state", lambda p: f"{p['late']}"),
        ("missed after attach", lambda p: f"{p['missed_after']} of {p['after']} ({p['missed_pct']:.3f} %)"),
        ("missed, start-up included", lambda p: f"{p['missed_all']}"),
        ("tick compute p50 / p99 (us)", lambda p: f"{p['tick_p50']:.1f} / {p['tick_p99']:.1f}"),
        ("joint wake-up late p99/max (us)", lambda p: f"{p['wake_p99']:.0f} / {p['wake_max']:.0f}"),
        ("1 kHz periods run / skipped", _periods_cell),
        ("due periods w/o command (missed+skipped)", _due_cell),
        ("trainings finished (failed)", lambda p: f"{p['trainings']} ({p['training_failures']})"),
        ("frame streams x rate (Hz)", _frames_cell),
        ("telemetry subs: samples (Hz)", _telemetry_cell),
        ("telemetry samples with stale", lambda p: str(sum(t["stale_samples"] for t in p["telemetry"])) if p["telemetry"] else "-"),
    ]  # fmt: skip
    width = max(len(r[0]) for r in rows)
    cells = [[f(p) for _, p in phases] for _, f in rows]
    cw = [max(len(n), *(len(c[i]) for c in cells)) for i, n in enumerate(names)]
    targets = a.p99_target_us is not None or a.missed_target_percent is not None
    print(f"{'figure':<{width}} | " + " | ".join(f"{n:<{w}}" for n, w in zip(names, cw)) + (" | target" if targets else ""))
    print("-" * width + "-|-" + "-|-".join("-" * w for w in cw) + ("-|-------" if targets else ""))
    for (label, _), row in zip(rows, cells):
        line = f"{label:<{width}} | " + " | ".join(f"{c:<{w}}" for c, w in zip(row, cw))
        verdict = _verdict(label, [p for _, p in phases], a)
        print(line + (f" | {verdict}" if verdict else ""))
    return 0


def _verdict(label: str, phases: list, a) -> str:
    def judge(values, limit, unit):
        return f"<= {limit:g} {unit}: " + ", ".join("within" if v <= limit else "over" for v in values)

    if label.startswith("latency p99 (") and a.p99_target_us is not None:
        return judge([p["p99"] for p in phases], a.p99_target_us, "us")
    if label.startswith("missed after") and a.missed_target_percent is not None:
        return judge([p["missed_pct"] for p in phases], a.missed_target_percent, "%")
    return ""


def _periods_cell(p) -> str:
    due = p["periods"] + p["skipped"]  # skipped: periods the joint side's late wake-ups never ran
    return f"{p['periods']} / {p['skipped']} ({100.0 * p['skipped'] / due if due else 0.0:.1f} % skipped)"


def _due_cell(p) -> str:
    due, lost = p["periods"] + p["skipped"], p["missed_all"] + p["skipped"]
    return f"{lost} of {due} ({100.0 * lost / due if due else 0.0:.2f} %)"


def _frames_cell(p) -> str:
    f = p["frames"]
    if not f:
        return "-"
    lo, hi = min(x["rate_min_hz"] for x in f), max(x["rate_max_hz"] for x in f)
    own = sum(x["own_streams"] for x in f)
    return f"{sum(x['streams'] for x in f)} x {lo:.1f}-{hi:.1f} ({own} own, {len(f)} proc)"


def _telemetry_cell(p) -> str:
    t = p["telemetry"]
    if not t:
        return "-"
    return f"{len(t)}: " + ", ".join(f"{x['samples']} ({x['rate_hz']:.0f})" for x in t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("frames")
    f.add_argument("--connect", required=True)
    f.add_argument("--robot", required=True)
    f.add_argument("--skill", required=True)
    f.add_argument("--demos", required=True)
    f.add_argument("--streams", type=int, default=16, help="streams in all (the skill's own frames first)")
    f.add_argument("--first", type=int, default=0, help="this process publishes streams first..first+count-1")
    f.add_argument("--count", type=int, default=0, help="0: all from --first")
    f.add_argument("--hz", type=float, default=120.0)
    f.add_argument("--restart-every", type=float, default=2.5)
    f.add_argument("--seconds", type=float, default=3600.0)
    f.add_argument("--out", required=True)
    t = sub.add_parser("telemetry")
    t.add_argument("--connect", required=True)
    t.add_argument("--robot", required=True)
    t.add_argument("--seconds", type=float, default=3600.0)
    t.add_argument("--out", required=True)
    r = sub.add_parser("report")
    r.add_argument("--phase", action="append", required=True, help="NAME=DIR")
    r.add_argument("--p99-target-us", type=float)
    r.add_argument("--missed-target-percent", type=float)
    a = ap.parse_args()
    signal.signal(signal.SIGTERM, _on_term)
    signal.signal(signal.SIGINT, _on_term)
    return {"frames": frames, "telemetry": telemetry, "report": report}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
