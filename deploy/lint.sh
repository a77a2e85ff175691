#!/usr/bin/env bash
# CI's lints (.ci/run runs this before deploy/test.sh; a user's test command does not): rustfmt,
# clippy on every target with warnings denied, ruff on the Python client, shellcheck on
# deploy/*.sh, the crates' layering (no iceoryx2 in the trainer, router and CLI, no CDR in
# the model), and the house's sizes (deploy/house.py against deploy/house-known.txt: README
# under 200 lines, functions up to 80, source files up to 700, no document outside the
# repository; today's offenders may only shrink). Runs them all, then fails if any failed,
# each with the command that shows (or fixes) it. Installs what it can: rustfmt and clippy
# (rustup), the virtualenv with ruff and the MuJoCo library clippy's build links
# (deploy/mujoco-setup.sh), shellcheck (apt-get, as root).
set -euo pipefail
cd "$(dirname "$0")/.."
begun=$(date +%s)

if ! command -v cargo >/dev/null; then
    echo "cargo not found: install the Rust toolchain (rustup) first" >&2
    exit 1
fi
if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
    if command -v rustup >/dev/null; then
        echo "== installing rustfmt and clippy (rustup component add)"
        rustup component add rustfmt clippy
    else
        echo "cargo fmt or cargo clippy not found: rustup component add rustfmt clippy" >&2
        exit 1
    fi
fi
if ! command -v shellcheck >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "== installing shellcheck (apt-get)"
        apt-get install -y -qq shellcheck >/dev/null \
            || { apt-get update -qq && apt-get install -y -qq shellcheck >/dev/null; }
    else
        echo "shellcheck not found and not installed here (not root, or no apt-get): apt-get install shellcheck" >&2
        exit 1
    fi
fi
echo "== Python virtualenv and MuJoCo (deploy/mujoco-setup.sh; clippy builds skillspring-mujoco)"
bash deploy/mujoco-setup.sh

failed=()
# lint NAME FIX COMMAND...: runs COMMAND, and on failure remembers NAME and how to fix it.
lint() {
    local name=$1 fix=$2
    shift 2
    echo "== $name"
    if ! "$@"; then
        failed+=("$name: $fix")
    fi
}

lint rustfmt "cargo fmt --all" \
    cargo fmt --all --check
lint clippy "fix the findings above (some with cargo clippy --fix)" \
    cargo clippy --workspace --all-targets --locked -- -D warnings
# Only `ruff check`: `ruff format` would rewrite ~300 lines of the client, not adopted yet.
lint ruff "fix the findings above (.venv/bin/ruff check clients/python; many with --fix)" \
    .venv/bin/ruff check clients/python
# -x: follow the scripts a script sources (soak.sh sources load.sh).
lint shellcheck "fix, or annotate with # shellcheck disable=SCxxxx and the reason" \
    shellcheck -x deploy/*.sh
# layering: no iceoryx2 where there is no shared memory, no CDR in the pure model.
# absent CRATE DEP: fails, naming the dependency, if CRATE's normal dependencies include DEP.
absent() {
    if cargo tree -p "$1" -e normal --locked --prefix none | grep -q "^$2 "; then
        echo "$1 depends on $2 (cargo tree -p $1 -i $2 shows through what)" >&2
        return 1
    fi
}
layering() {
    local ok=0 crate
    for crate in skillspring-trainer skillspring-router skillspring-cli; do
        absent "$crate" iceoryx2 || ok=1
    done
    absent skillspring-model cdr-encoding || ok=1
    return $ok
}
lint layering "move the dependency behind the crate that needs it (ARCHITECTURE.md)" \
    layering
lint house "shrink them (python3 deploy/house.py --help says what each kind means)" \
    python3 deploy/house.py

echo "== lints took $(($(date +%s) - begun)) s"
if [ ${#failed[@]} -gt 0 ]; then
    printf 'lint failed: %s\n' "${failed[@]}" >&2
    exit 1
fi
echo "lints passed"
