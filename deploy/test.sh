#!/usr/bin/env bash
# Every test of the project, on a fresh machine: creates the Python virtualenv (.venv) with
# pinned packages and links the mujoco wheel's engine library (deploy/mujoco-setup.sh; first,
# since skillspring-mujoco links it when the workspace builds), builds the workspace, runs the
# Rust tests (unit, property, conformance, CLI end to end), installs the Python client
# (clients/python) and runs the Python tests against the built binaries (the client's start the
# real services on loopback), then the load test. The lints are CI's (deploy/lint.sh), not here.
# The pbdlib reference data beside the checkout is used when present; a test missing any
# prerequisite says so and skips, or fails under CI=true (tests/support skip_or_fail).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null; then
    echo "cargo not found: install the Rust toolchain (rustup) first" >&2
    exit 1
fi

echo "== Python virtualenv and MuJoCo (deploy/mujoco-setup.sh)"
# Before the build: skillspring-mujoco links .venv/mujoco/libmujoco.so, from the mujoco wheel.
# As root with apt-get (CI), --render also installs libosmesa6 for the offscreen render test.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    bash deploy/mujoco-setup.sh --render
    # proto/tests/shm_layout.rs compiles the C header; under CI=true a missing compiler fails it.
    if ! command -v cc >/dev/null; then
        echo "== installing gcc (apt-get) for the C header's layout test"
        apt-get install -y -qq gcc >/dev/null || { apt-get update -qq && apt-get install -y -qq gcc >/dev/null; }
    fi
else
    bash deploy/mujoco-setup.sh
    if ! .venv/bin/python -c 'import ctypes.util, sys; sys.exit(ctypes.util.find_library("OSMesa") is None)'; then
        echo "note: libosmesa6 is missing and not installed here (not root, or no apt-get): the render" \
            "tests (clients/python/tests/test_render.py) will skip, or fail under CI=true; apt-get install libosmesa6 as root"
    fi
    command -v cc >/dev/null \
        || echo "note: no C compiler (cc): the C header's layout test will skip, or fail under CI=true; apt-get install gcc as root"
fi

echo "== building (release)"
cargo build --release --workspace --locked

echo "== Rust tests"
# --show-output: the figures tests print (fuzz counts, distances, limits hit) stay visible.
cargo test --release --workspace --locked -- --show-output

echo "== Python tests"
# The Python client as a user installs it (not editable: the tests use the installed copy).
.venv/bin/python -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps ./clients/python
SKILL_BIN="$PWD/target/release/skill" .venv/bin/python -m pytest -q -rs tests/python clients/python/tests

echo "== load test (8 trainings, 16 frame streams, 4 telemetry subscribers beside the 1 kHz loop)"
# Its figures are printed, never asserted (a noisy machine is not a failure); it fails only
# when something did not run: a service died, a training failed, a load process failed.
bash deploy/load.sh --seconds 10
