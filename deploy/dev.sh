#!/usr/bin/env bash
# The whole system on this host, for development, on loopback only: a trainer, and a joint side
# (joint-sim, or the MuJoCo arms) and a reproducer for one robot, until Ctrl-C or SIGTERM, which
# stops all three.
#
#   deploy/dev.sh [--dir DIR] [--robot ROBOT] [--skill SKILL] [--port PORT] [--autostart]
#                 [--mujoco] [--start X,Y,Z]
#
#   --dir DIR      the trainer's data (DIR/trainer-data) and the logs (DIR/*.log); default a
#                  new temporary directory, kept at the end so the logs can be read
#   --robot ROBOT  the robot id of the joint side and the reproducer (default arm)
#   --skill SKILL  the skill the reproducer follows (default reach)
#   --port PORT    the trainer listens on tcp/127.0.0.1:PORT (default 7447, `skill`'s default;
#                  with another port, give the clients --connect)
#   --autostart    the reproducer starts the skill on its first model (else: control-robot start)
#   --mujoco       the joint side is skillspring-mujoco (two Franka Panda arms in MuJoCo; the
#                  reproducer drives effector 0, the right arm; the left one holds) instead of
#                  joint-sim
#   --start X,Y,Z  where the hand starts (m; default 0,0,0 on joint-sim, MuJoCo's own start
#                  with --mujoco)
#
# The binaries are target/release's; if one is missing it builds the workspace
# (cargo build --release --workspace --locked), and with --mujoco skillspring-mujoco (cargo
# build --release -p skillspring-mujoco --locked). The joint side and the reproducer share an
# iceoryx2 prefix of their own (devPORT_), so they never meet another run's robot of the same
# name.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() {
    sed -n '2,26p' "$0" | sed 's/^# \{0,1\}//'
}

dir=
robot=arm
skill=reach
port=7447
autostart=()
# shellcheck disable=SC2100 # a name (the joint-sim binary), not arithmetic
joint=joint-sim
start=()
while [ $# -gt 0 ]; do
    case $1 in
        -h | --help) usage; exit 0 ;;
        --dir) dir=${2:?--dir takes a directory}; shift 2 ;;
        --robot) robot=${2:?--robot takes a robot id}; shift 2 ;;
        --skill) skill=${2:?--skill takes a skill name}; shift 2 ;;
        --port) port=${2:?--port takes a port number}; shift 2 ;;
        --autostart) autostart=(--autostart); shift ;;
        --mujoco) joint=mujoco; shift ;;
        --start) start=(--start "${2:?--start takes X,Y,Z}"); shift 2 ;;
        *) echo "dev.sh: unknown argument \`$1\`" >&2; usage >&2; exit 2 ;;
    esac
done
if [[ ! $port =~ ^[0-9]+$ ]] || [ "$port" -lt 1 ] || [ "$port" -gt 65535 ]; then
    echo "dev.sh: --port must be 1..65535, got \`$port\`" >&2
    exit 2
fi

if [ "$joint" = joint-sim ] && [ ${#start[@]} = 0 ]; then
    # shellcheck disable=SC2054 # one argument, a comma-separated point
    start=(--start 0,0,0)
fi

bin=target/release
for b in skillspring-trainer skillspring-joint-sim skillspring-reproducer skill; do
    if [ ! -x "$bin/$b" ]; then
        echo "== $bin/$b is missing: building the workspace" >&2
        cargo build --release --workspace --locked >&2
        break
    fi
done
if [ "$joint" = mujoco ] && [ ! -x "$bin/skillspring-mujoco" ]; then
    echo "== $bin/skillspring-mujoco is missing: building it" >&2
    cargo build --release -p skillspring-mujoco --locked >&2
fi

if [ -z "$dir" ]; then
    dir=$(mktemp -d "${TMPDIR:-/tmp}/skillspring-dev.XXXXXX")
fi
mkdir -p "$dir"
endpoint=tcp/127.0.0.1:$port
# iceoryx2 resource names: a prefix per port, so that two runs at once (on two ports) never
# share a robot, and runs one after the other reuse the same names instead of piling up
# iceoryx2's per-prefix files in /dev/shm.
iox_prefix="dev${port}_"

# The services, newest first, so that they stop in reverse order: the reproducer before the
# joint side (which then holds the robot), the trainer last.
pids=()
# shellcheck disable=SC2317 # invoked by the traps below
stop_all() {
    trap - INT TERM EXIT
    local pid
    for pid in "${pids[@]}"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    # Each stops on SIGTERM within a few seconds; one that does not is killed.
    for pid in "${pids[@]}"; do
        for _ in $(seq 50); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -KILL "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    done
    echo "== stopped; logs and data in $dir" >&2
}
trap 'stop_all; exit 130' INT
trap 'stop_all; exit 143' TERM
trap 'stop_all' EXIT

echo "== trainer on $endpoint (data $dir/trainer-data, log $dir/trainer.log)" >&2
"$bin/skillspring-trainer" --listen "$endpoint" --data-dir "$dir/trainer-data" \
    >"$dir/trainer.out" 2>"$dir/trainer.log" &
pids=("$!")

# The trainer answers once its store is loaded and its session is open: with the skill's demos,
# or, on a new data directory, with its refusal "no skill `SKILL`" (the CLI's exit code is 2
# for that and for no reply alike, so the words tell them apart).
for attempt in $(seq 40); do
    if answer=$("$bin/skill" demo ls --skill "$skill" --connect "$endpoint" --timeout 1 2>&1) ||
        [[ $answer == *"no skill \`$skill\`"* ]]; then
        break
    fi
    if ! kill -0 "${pids[0]}" 2>/dev/null || [ "$attempt" = 40 ]; then
        echo "dev.sh: the trainer did not answer on $endpoint; its log:" >&2
        tail -n 20 "$dir/trainer.log" >&2
        exit 1
    fi
    sleep 0.25
done

echo "== $joint and reproducer of robot $robot, skill $skill (logs $dir/$joint.log, $dir/reproducer.log)" >&2
"$bin/skillspring-$joint" --robot "$robot" --iox-prefix "$iox_prefix" "${start[@]}" \
    --connect "$endpoint" >"$dir/$joint.out" 2>"$dir/$joint.log" &
pids=("$!" "${pids[@]}")
"$bin/skillspring-reproducer" --robot "$robot" --skill "$skill" --iox-prefix "$iox_prefix" \
    --connect "$endpoint" "${autostart[@]}" >"$dir/reproducer.out" 2>"$dir/reproducer.log" &
pids=("$!" "${pids[@]}")

connect=
if [ "$port" != 7447 ]; then
    connect=" --connect $endpoint"
fi
cat <<EOF

skillspring is running on $endpoint (loopback only). From this directory:
  $bin/skill synth --no-distractor -o $dir/$skill.demos.json
  $bin/skill demo add --skill $skill $dir/$skill.demos.json$connect
  $bin/skill demo ls --skill $skill$connect
  $bin/skill train --skill $skill --components 3 --wait$connect
  $bin/publish-frame --skill $skill --frame start --xyz 0,0,0 --seconds 60$connect &
  $bin/publish-frame --skill $skill --frame goal --xyz 0.3,0,0.2 --seconds 60$connect &
  $bin/control-robot --robot $robot$connect start        (stop, reset, select, time-scale, status)
  $bin/watch-telemetry --robot $robot --count 10$connect
(control-robot, publish-frame and watch-telemetry are built with the workspace: examples/.)
Ctrl-C stops everything.
EOF

# Runs until a signal, or until one of the services ends by itself (then all stop).
set +e
wait -n "${pids[@]}"
status=$?
set -e
echo "dev.sh: a service ended by itself (exit status $status); see the logs in $dir" >&2
exit 1
