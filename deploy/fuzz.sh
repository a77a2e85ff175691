#!/usr/bin/env bash
# The fuzz targets of tests/fuzz.rs for longer (docs/limits.md): every wire
# decoder in process, then every key of proto/WIRE.md on a running trainer, reproducer and
# joint-sim on loopback. Prints the payloads tried per target; exits non-zero on a finding.
# usage: deploy/fuzz.sh [SECONDS per target, default 600] [SEED, default 1]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
seed=${2:-1}
cargo build --release --workspace --locked >&2
for target in decode live; do
    echo "== $target for $seconds s (seed $seed)"
    target/release/skillspring-fuzz "$target" --seconds "$seconds" --seed "$seed"
done
