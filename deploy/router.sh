#!/usr/bin/env bash
# Starts the zenoh router of a skillspring site with CONFIG (a zenohd json5 configuration, such
# as deploy/zenohd-router.json5 or the router.json5 of deploy/secure/make-certs.sh):
#
#   deploy/router.sh CONFIG
#
# It runs the real zenohd when a 1.10.x one is on PATH (the services' zenoh version; install it
# with `cargo install zenohd --version 1.10.2 --locked`), otherwise skillspring-router, a
# router-mode session of the same zenoh (from PATH, else target/release of this repository,
# built if missing). TLS and access control act the same in both. The first line printed says
# which one runs. It runs in the foreground until SIGINT/SIGTERM (exec: the signal reaches it).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

if [ $# -ne 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
    sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'
    [ $# -eq 1 ] && exit 0
    exit 2
fi
config=$1
if [ ! -r "$config" ]; then
    echo "router.sh: cannot read $config" >&2
    exit 2
fi

if command -v zenohd >/dev/null 2>&1; then
    version=$(zenohd --version 2>/dev/null | grep -oE '[0-9]+\.[0-9]+\.[0-9]+' | head -1 || true)
    case "$version" in
        1.10.*)
            echo "router.sh: running zenohd $version ($(command -v zenohd)) with $config"
            exec zenohd -c "$config"
            ;;
        *)
            echo "router.sh: zenohd ${version:-of an unknown version} is not 1.10.x, the services' zenoh: using skillspring-router" >&2
            ;;
    esac
fi

if command -v skillspring-router >/dev/null 2>&1; then
    router=$(command -v skillspring-router)
else
    router="$root/target/release/skillspring-router"
    if [ ! -x "$router" ]; then
        echo "router.sh: building skillspring-router (cargo build --release -p skillspring-router)" >&2
        (cd "$root" && cargo build --release --locked -p skillspring-router)
    fi
fi
echo "router.sh: zenohd not installed: running $router (a zenoh 1.10 router session) with $config"
exec "$router" "$config"
