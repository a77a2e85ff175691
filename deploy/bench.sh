#!/usr/bin/env bash
# Side-by-side speed of skillspring against the vectorised numpy peer (../shared/bench/np_tpgmm.py),
# same machine, same run: one full EM fit (init included, file loading excluded) on lqr01
# (when ../shared/data is present) and on a generated 3-D, 3-frame data set, plus the real-time
# tick (K = 6, P = 3, D = 3, every frame changed before each tick); then the tick with the
# hand's orientation side by side with the position-only tick (docs/benchmarks.md).
# Every figure is printed as a JSON line and all of them are written, as one JSON list, to
# bench.json (or $BENCH_JSON).
# usage: deploy/bench.sh [repeat [rounds]]
set -euo pipefail
cd "$(dirname "$0")/.."
repeat=${1:-50}
rounds=${2:-5}
cargo build --release -p skillspring-cli --locked >&2
skill=target/release/skill
if [ ! -x .venv/bin/python ]; then python3 -m venv .venv; fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
peer=../shared/bench/np_tpgmm.py
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
out=${BENCH_JSON:-bench.json}
lines="$work/lines"
: > "$lines"
"$skill" synth --dim 3 --demos 6 --seed 1 -o "$work/synth3.demos.json" 2>/dev/null

compare() { # name demos K
    local ours theirs
    ours=$("$skill" bench "$2" --components "$3" --repeat "$repeat")
    if [ -f "$peer" ]; then
        # OpenBLAS tuning variables slow a current numpy; unset them for the peer only.
        theirs=$(env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE .venv/bin/python "$peer" "$2" "$3" "$repeat")
    else
        theirs='{"median_s": null}'
        echo "numpy peer not found at $peer: skipping the comparison" >&2
    fi
    .venv/bin/python - "$1" "$ours" "$theirs" <<'PY' | tee -a "$lines"
import json, sys
name, ours, theirs = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
peer = theirs.get("median_s")
ratio = f"{peer / ours['em_median_s']:.1f}x" if peer else "n/a"
print(json.dumps({"case": name, "points": ours["points"], "K": ours["components"], "P": ours["frames"],
                  "D": ours["dim"], "iterations": ours["iterations"], "em_median_s": ours["em_median_s"],
                  "numpy_median_s": peer, "speedup": ratio, "tick_median_ns": ours["tick_median_ns"],
                  "tick_p99_ns": ours["tick_p99_ns"]}))
PY
}
if [ -f ../shared/data/pbdlib/lqr01.demos.json ]; then
    compare lqr01 ../shared/data/pbdlib/lqr01.demos.json 3
else
    echo "../shared/data/pbdlib not found: skipping lqr01" >&2
fi
compare synth3 "$work/synth3.demos.json" 6

# EM on one thread and on two, alternated: 20 000 points (20 demos of 1000), K = 6, P = 3, D = 3.
"$skill" synth --dim 3 --demos 20 --samples 1000 --seed 1 -o "$work/synth20k.demos.json" 2>/dev/null
for _ in $(seq "$rounds"); do
    for threads in 1 2; do
        "$skill" bench "$work/synth20k.demos.json" --components 6 --repeat 5 --ticks 1000 --threads "$threads" |
            .venv/bin/python -c '
import json, sys
v = json.load(sys.stdin)
print(json.dumps({"case": "em threads", "points": v["points"], "K": v["components"], "P": v["frames"], "threads": v["threads"],
                  "iterations": v["iterations"], "em_median_s": v["em_median_s"], "log_likelihood": v["log_likelihood"]}))' | tee -a "$lines"
    done
done

# The tick with orientation (docs/method.md, item 12) side by side with the position-only tick:
# the sweeping task's right arm with and without the hand's q (the same positions and frames),
# K = 6, P = 3, D = 3, only the other hand's frame moving; alternated, `rounds` rounds (the VM is
# noisy), then one round under SCHED_FIFO 50 when run as root.
"$skill" synth --task sweep --arm right --seed 1 -o "$work/sweep.demos.json" 2>/dev/null
"$skill" synth --task sweep --arm right --seed 1 --orientation -o "$work/sweep-q.demos.json" 2>/dev/null
moving=(--moving other_hand)
tick() { # label demos [command prefix...]; the frames of "${moving[@]}" change before each tick
    local label=$1 demos=$2
    shift 2
    "$@" "$skill" bench "$demos" --components 6 --repeat 1 "${moving[@]}" |
        .venv/bin/python -c '
import json, sys
label, v = sys.argv[1], json.load(sys.stdin)
o = v["orientation"] or {}
us = lambda k: round(v[k] / 1000, 2)
print(json.dumps({"case": label, "tick_median_us": us("tick_median_ns"), "tick_p99_us": us("tick_p99_ns"),
                  "command_median_us": us("tick_command_median_ns"), "command_p99_us": us("tick_command_p99_ns"),
                  "static_median_us": us("tick_static_median_ns"), "static_p99_us": us("tick_static_p99_ns"),
                  "path": v["tick_path"],
                  **({f"dynamic_{k[5:-3]}_us": round(x / 1000, 2) for k, x in v["dynamic"].items()} if v["dynamic"] else {}),
                  **{k: o[k] for k in o}}))' "$label" | tee -a "$lines"
}
for _ in $(seq "$rounds"); do
    tick position "$work/sweep.demos.json"
    tick orientation "$work/sweep-q.demos.json"
done
# The worst case: every frame set to a new pose before each tick.
moving=()
for _ in $(seq "$rounds"); do
    tick "position, every frame moving" "$work/sweep.demos.json"
done
moving=(--moving other_hand)
if [ "$(id -u)" = 0 ] && command -v chrt >/dev/null; then
    tick "position, chrt -f 50" "$work/sweep.demos.json" chrt -f 50
    tick "orientation, chrt -f 50" "$work/sweep-q.demos.json" chrt -f 50
else
    echo "not root: no SCHED_FIFO round" >&2
fi
.venv/bin/python -c 'import json, sys; print(json.dumps([json.loads(l) for l in open(sys.argv[1])], indent=1))' "$lines" > "$out"
echo "wrote $out" >&2
