#!/usr/bin/env bash
# The main job with the services: starts a trainer on loopback, generates demonstrations of
# "reach the goal frame along its x axis", sends them to the trainer, trains there (with a
# progress bar), fetches the model and reproduces it in a new situation. Files go to
# example-out/ (or $1); the trainer's data and log stay there too.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-example-out}
mkdir -p "$out"
cargo build --release -p skillspring-cli -p skillspring-trainer --locked >&2
bin=target/release
port=${SKILLSPRING_PORT:-7447}
endpoint=tcp/127.0.0.1:$port

echo "== starting skillspring-trainer on $endpoint (log: $out/trainer.log)"
"$bin/skillspring-trainer" --listen "$endpoint" --data-dir "$out/trainer-data" 2>"$out/trainer.log" &
trainer=$!
trap 'kill -TERM $trainer 2>/dev/null; wait $trainer 2>/dev/null || true' EXIT

"$bin/skill" example --out "$out" >/dev/null   # demos and a new situation, generated here
echo "== adding the demonstrations"
for attempt in $(seq 20); do
    if "$bin/skill" demo add --skill reach "$out/reach.demos.json" --connect "$endpoint" --timeout 2; then break; fi
    [ "$attempt" = 20 ] && { echo "the trainer did not answer; see $out/trainer.log" >&2; exit 1; }
    sleep 0.5
done
echo "== training on the trainer"
"$bin/skill" train --skill reach --components 5 --wait --connect "$endpoint"
"$bin/skill" model get --skill reach -o "$out/remote.model.json" --connect "$endpoint"
echo "== reproducing in a new situation"
start=$(python3 -c "import json; f=json.load(open('$out/new.frames.json')); print(','.join(str(v + 0.05) for v in f['frames'][0]['b']))")
"$bin/skill" reproduce "$out/remote.model.json" --frames "$out/new.frames.json" --x0="$start" --steps 300 -o "$out/remote.repro.json"
python3 - "$out" <<'PY'
import json, math, sys
out = sys.argv[1]
goal = json.load(open(f"{out}/new.frames.json"))["frames"][1]["b"]
end = json.load(open(f"{out}/remote.repro.json"))["x"][-1]
print(f"== the reproduction ends {1000 * math.dist(goal, end):.1f} mm from the new goal {[round(g, 3) for g in goal]}")
PY
