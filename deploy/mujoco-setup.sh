#!/usr/bin/env bash
# What skillspring-mujoco needs before it builds, from the mujoco wheel (nothing downloaded at
# build time): the virtualenv .venv (created if missing) with the pinned packages of
# tests/python/requirements.txt (mujoco, gymnasium-robotics for the Panda model, the test
# packages), and .venv/mujoco/libmujoco.so -> the wheel's libmujoco.so.<version>, the folder
# .cargo/config.toml gives mujoco-rs's build (MUJOCO_DYNAMIC_LINK_DIR).
#   --render  also Debian's libosmesa6 for offscreen pictures (python -m skillspring.render,
#             MUJOCO_GL=osmesa), installed with apt-get when missing and running as root.
# Safe to run again: quiet unless it changes something or something is wrong.
set -euo pipefail
cd "$(dirname "$0")/.."

render=0
for arg in "$@"; do
    case "$arg" in
        --render) render=1 ;;
        -h | --help)
            sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "mujoco-setup.sh: unknown argument $arg (see --help)" >&2
            exit 2
            ;;
    esac
done

fail() {
    echo "mujoco-setup.sh: $1" >&2
    exit 1
}

if [ ! -x .venv/bin/python ]; then
    command -v python3 >/dev/null || fail "python3 not found: install Python 3.10 or newer (apt-get install python3 python3-venv)"
    echo "== creating the Python virtualenv .venv"
    python3 -m venv .venv || fail "python3 -m venv .venv failed (on Debian: apt-get install python3-venv)"
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt \
    || fail "installing tests/python/requirements.txt into .venv failed (pip's message above)"

# The wheel's folder and version, from the installed package itself.
found=$(.venv/bin/python -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__)); print(mujoco.__version__)') \
    || fail "the mujoco package in .venv does not import (Python's error above)"
wheel_dir=$(sed -n 1p <<<"$found")
version=$(sed -n 2p <<<"$found")
library="$wheel_dir/libmujoco.so.$version"
# shellcheck disable=SC2010 # only names shown in an error message, never iterated
[ -f "$library" ] || fail "the mujoco $version wheel has no $library (found: $(ls "$wheel_dir" | grep '^libmujoco' | tr '\n' ' '))"

# Relative links, so the checkout can move. ln only when a link is missing or points elsewhere.
link() { # link NAME TARGET: .venv/mujoco/NAME -> TARGET
    if [ "$(readlink ".venv/mujoco/$1" 2>/dev/null || true)" != "$2" ]; then
        ln -sfn "$2" ".venv/mujoco/$1"
        echo "linked .venv/mujoco/$1 -> $2"
    fi
}
mkdir -p .venv/mujoco
link "libmujoco.so.$version" "$(realpath --relative-to=.venv/mujoco "$library")"
link libmujoco.so "libmujoco.so.$version"
[ -e .venv/mujoco/libmujoco.so ] || fail ".venv/mujoco/libmujoco.so does not lead to $library"

if [ "$render" = 1 ]; then
    # The same test as skillspring.render's (ctypes finds libOSMesa through the linker cache).
    has_osmesa() { .venv/bin/python -c 'import ctypes.util, sys; sys.exit(ctypes.util.find_library("OSMesa") is None)'; }
    if ! has_osmesa; then
        if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
            fail "offscreen rendering needs Debian's libosmesa6, which is missing: run as root: apt-get install libosmesa6 (or this script with --render as root)"
        fi
        echo "== installing libosmesa6 (offscreen rendering)"
        log=$(mktemp)
        if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends libosmesa6; } >"$log" 2>&1; then
            cat "$log" >&2
            rm -f "$log"
            fail "apt-get install libosmesa6 failed (its output above)"
        fi
        rm -f "$log"
        has_osmesa || fail "libosmesa6 is installed but libOSMesa is not found (ldconfig -p | grep OSMesa)"
    fi
fi
