#!/usr/bin/env bash
# Side-by-side speed of skillspring against the vectorised numpy peer (../shared/bench/np_tpgmm.py),
# same machine, same run: one full EM fit (init included, file loading excluded) on lqr01
# (when ../shared/data is present) and on a generated 3-D, 3-frame data set, plus the real-time
# tick (K = 6, P = 3, D = 3, every frame changed before each tick).
# usage: deploy/bench.sh [repeat]
set -euo pipefail
cd "$(dirname "$0")/.."
repeat=${1:-50}
cargo build --release -p skillspring-cli --locked >&2
skill=target/release/skill
if [ ! -x .venv/bin/python ]; then python3 -m venv .venv; fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
peer=../shared/bench/np_tpgmm.py
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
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
    .venv/bin/python - "$1" "$ours" "$theirs" <<'PY'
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
