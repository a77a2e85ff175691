#!/usr/bin/env bash
# The main job: the whole system, live, on this machine. Starts a trainer, a robot (two Franka
# Panda arms in MuJoCo, the right one driven; joint-sim's point mass with --robot joint-sim or
# when MuJoCo cannot run here) and a reproducer on loopback; sends demonstrations of "reach the
# goal frame along its x axis" and trains on the trainer (a progress bar); streams the goal
# frame at 50 Hz, runs the skill at 1 kHz and pushes the hand mid-motion; then prints how far
# the push moved the hand, how far from the goal it ended, the loop's figures and the files
# written: OUT/live-paths.png (planned and live paths, the push marked), OUT/live.png (each
# axis against time) and, with MuJoCo, a rendered frame at the push's peak (OUT/frame-*.png).
#
#   bash deploy/example.sh [OUT] [--out OUT] [--robot mujoco|joint-sim]     (OUT: example-out)
#
# First it creates what it needs: the virtualenv .venv with the pinned packages and MuJoCo's
# engine library (deploy/mujoco-setup.sh, with --render as root with apt-get: libosmesa6 for
# the rendered frame), the Python client installed into it, and the services built in release
# (skillspring-cli, -trainer, -reproducer, -joint-sim, -mujoco). The offline path, without
# services, is `skill example`. The services' logs stay in OUT/services/.
set -euo pipefail
cd "$(dirname "$0")/.."

out=example-out
robot=mujoco
while [ $# -gt 0 ]; do
    case "$1" in
        -h | --help)
            sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        --out) out=${2:?--out needs a directory}; shift ;;
        --out=*) out=${1#--out=} ;;
        --robot) robot=${2:?--robot needs mujoco or joint-sim}; shift ;;
        --robot=*) robot=${1#--robot=} ;;
        -*)
            echo "example.sh: unknown option $1 (see --help)" >&2
            exit 2
            ;;
        *) out=$1 ;;
    esac
    shift
done
case "$robot" in
    mujoco | joint-sim) ;;
    *)
        echo "example.sh: --robot must be mujoco or joint-sim, got $robot" >&2
        exit 2
        ;;
esac
command -v cargo >/dev/null || { echo "cargo not found: install the Rust toolchain (rustup) first" >&2; exit 1; }

echo "== the virtualenv and MuJoCo (deploy/mujoco-setup.sh)"
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    bash deploy/mujoco-setup.sh --render
else
    bash deploy/mujoco-setup.sh
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --force-reinstall ./clients/python

echo "== building the services (release)"
cargo build --release --locked -p skillspring-cli -p skillspring-trainer -p skillspring-reproducer -p skillspring-joint-sim
if [ "$robot" = mujoco ] && ! cargo build --release --locked -p skillspring-mujoco; then
    echo "note: skillspring-mujoco did not build (the messages above): MuJoCo cannot run here, running on joint-sim instead" >&2
    robot=joint-sim
fi

echo "== the live example (clients/python/examples/live.py)"
mkdir -p "$out"
.venv/bin/python clients/python/examples/live.py --robot "$robot" --out "$out"
