#!/usr/bin/env bash
# Load test of the robot side: the 1 kHz loop's latency and missed commands idle, then while
# 8 skills train at once on the trainer, 16 frame streams flow at 120 Hz and 4 clients
# subscribe to the robot's telemetry, side by side in one table. Everything on loopback
# (127.0.0.1, zenoh multicast scouting off): a trainer (temporary data directory), and per
# phase a fresh joint-sim and reproducer (a private iceoryx2 prefix), whose exit statistics
# (SIGTERM) give the figures, as `skill loop-bench` reads them. In both phases the reproducer's
# own frames are streamed and its skill restarted every 2.5 s (as loop-bench does), so the
# loop runs the skill; the loaded phase adds the load. Timings are reported, never asserted:
# the exit code is non-zero only when something failed to run (a service died, a training
# failed, a load process failed).
# usage: deploy/load.sh [--seconds N (30)] [--keep DIR] [--rt-priority P (joint-sim at P, the reproducer at P-1,
#                       as deploy/hosts/robot-host.env; default none)]
#                       [--p99-target-us X] [--missed-target-percent Y (print within/over target)]
# deploy/soak.sh sources this file for its functions (nothing runs then).
set -euo pipefail

LOAD_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BIN=$LOAD_ROOT/target/release
PY=$LOAD_ROOT/.venv/bin/python
STREAMS_PY=$LOAD_ROOT/deploy/load_streams.py
ROBOT=loadarm
SKILL=reach
TRAININGS=8          # skills trained at once (the trainer runs as many at a time)
STREAMS=16           # frame streams in the loaded phase (the first 3: the reproducer's own)
STREAM_HZ=120
STREAM_PROCS=4       # Python processes sharing the loaded phase's streams (4 each: one process does not keep 120 Hz for 16 under the load)
SUBSCRIBERS=4        # telemetry subscribers in the loaded phase
TRAIN_ARGS=(--components 8 --max-iter 300 --min-iter 5 --tol 0)  # one round: about 1-2 s of EM on one core
TRAIN_DEMOS=(--dim 3 --demos 12 --samples 1000)                  # per load skill: 12 000 samples
MAX_ROUNDS=1000      # bound on the training rounds of one worker
WARMUP=3             # seconds the load runs before the loop's processes start

PIDS=()              # every process started here, killed on exit
FAILED=()            # what failed to run
WORK=""
KEEP=""
ENDPOINT=""
TRAINER_PID=""
JOINT_PID=""
REPRO_PID=""
LOAD_PIDS=()         # the current phase's stream and telemetry processes
TRAIN_PIDS=()        # the current phase's training workers
JOINT_ARGS=()        # more joint-sim flags (--rt-priority N)
REPRO_ARGS=()        # more reproducer flags (--rt-priority N-1)

log() { printf '%s %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
fail() { log "FAILED: $*"; FAILED+=("$*"); }

cleanup() {
    local p
    for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    for p in "${PIDS[@]}"; do
        for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
        kill -KILL "$p" 2>/dev/null || true
    done
    wait 2>/dev/null || true
    if [ -n "$WORK" ] && [ -z "$KEEP" ]; then
        if ((${#FAILED[@]})); then log "kept $WORK (logs of what failed)"; else rm -rf "$WORK"; fi
    fi
}

# start NAME LOG CMD...: runs CMD in the background, its stderr (and stdout) in LOG; sets STARTED.
start() {
    local log=$2
    shift 2
    "$@" >"$log" 2>&1 &
    STARTED=$!
    PIDS+=("$STARTED")
}

# stop_wait PID SECONDS: SIGTERM, wait for the exit (SIGKILL after SECONDS); sets EXIT_CODE.
stop_wait() {
    local pid=$1 i
    kill -TERM "$pid" 2>/dev/null || true
    for ((i = 0; i < $2 * 10; i++)); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$pid" 2>/dev/null || true
    EXIT_CODE=0
    wait "$pid" 2>/dev/null || EXIT_CODE=$?
    forget "$pid"
}

forget() { # PID: reaped, no longer ours to kill on exit
    local p kept=()
    for p in "${PIDS[@]}"; do [ "$p" = "$1" ] || kept+=("$p"); done
    PIDS=("${kept[@]}")
}

alive() { # NAME PID
    if ! kill -0 "$2" 2>/dev/null; then fail "$1 (pid $2) died; see its log in $WORK"; return 1; fi
}

free_port() {
    "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

check_binaries() {
    local b
    for b in skill skillspring-trainer skillspring-reproducer skillspring-joint-sim; do
        [ -x "$BIN/$b" ] || { echo "$BIN/$b missing: cargo build --release --workspace" >&2; exit 2; }
    done
    [ -x "$PY" ] || { echo "$PY missing: python3 -m venv .venv && .venv/bin/pip install ./clients/python" >&2; exit 2; }
}

# setup: the work directory, the trainer, skill `reach` trained for the reproducer, and the
# demos of the load skills load0..load7 stored on the trainer.
setup() {
    check_binaries
    if [ -n "$KEEP" ]; then WORK=$KEEP; mkdir -p "$WORK"; else WORK=$(mktemp -d /tmp/skillspring-load.XXXXXX); fi
    ENDPOINT="tcp/127.0.0.1:$(free_port)"
    log "work directory $WORK, trainer on $ENDPOINT, load average $(cut -d' ' -f1-3 /proc/loadavg)"
    start trainer "$WORK/trainer.log" "$BIN/skillspring-trainer" --listen "$ENDPOINT" \
        --data-dir "$WORK/trainer-data" --max-concurrent-trainings "$TRAININGS"
    TRAINER_PID=$STARTED
    "$BIN/skill" synth --dim 3 --demos 6 --seed 1 -o "$WORK/$SKILL.demos.json" 2>/dev/null
    local i added=""
    for i in $(seq 50); do
        if "$BIN/skill" demo add --skill "$SKILL" "$WORK/$SKILL.demos.json" --connect "$ENDPOINT" --timeout 1 >/dev/null 2>&1; then
            added=1; break
        fi
        alive trainer "$TRAINER_PID" || exit 1
        sleep 0.2
    done
    [ -n "$added" ] || { fail "the trainer did not take demos"; exit 1; }
    "$BIN/skill" train --skill "$SKILL" --components 6 --wait --connect "$ENDPOINT" >/dev/null 2>"$WORK/train-$SKILL.log" \
        || { fail "training $SKILL"; exit 1; }
    for ((i = 0; i < TRAININGS; i++)); do
        "$BIN/skill" synth "${TRAIN_DEMOS[@]}" --seed $((11 + i)) -o "$WORK/load$i.demos.json" 2>/dev/null
        "$BIN/skill" demo add --skill "load$i" "$WORK/load$i.demos.json" --connect "$ENDPOINT" >/dev/null 2>>"$WORK/demo-add.log" \
            || { fail "adding the demos of load$i"; exit 1; }
    done
    # joint-sim starts where demo 0 of `reach` starts, the situation whose frames are streamed.
    START_X=$("$PY" -c 'import json, sys; print(",".join(map(str, json.load(open(sys.argv[1]))["demos"][0]["x"][0])))' \
        "$WORK/$SKILL.demos.json")
    log "trainer ready: $SKILL trained, demos of load0..load$((TRAININGS - 1)) stored"
}

# train_worker I DEADLINE LOG: trains skill load<I> round after round until DEADLINE (epoch
# seconds) or MAX_ROUNDS; one line per round in LOG (`ok END_EPOCH SECONDS` or `fail ...`).
train_worker() {
    local i=$1 deadline=$2 out=$3 round=0 t0 child=""
    trap '[ -n "$child" ] && kill -TERM "$child" 2>/dev/null; exit 0' TERM
    while ((round < MAX_ROUNDS)) && (($(date +%s) < deadline)); do
        t0=$EPOCHREALTIME
        "$BIN/skill" train --skill "load$i" "${TRAIN_ARGS[@]}" --wait --wait-timeout 300 \
            --connect "$ENDPOINT" >/dev/null 2>>"$out.err" &
        child=$!
        if wait "$child"; then
            awk -v a="$t0" -v b="$EPOCHREALTIME" 'BEGIN { printf "ok %.3f %.3f\n", b, b - a }' >>"$out"
        else
            echo "fail $EPOCHREALTIME exit $?" >>"$out"
            return 1
        fi
        child=""
        round=$((round + 1))
    done
}

# start_load DIR MODE DEADLINE: MODE idle streams the reproducer's own frames (and restarts
# its skill); loaded adds the other streams, the telemetry subscribers and the trainings.
start_load() {
    local dir=$1 mode=$2 deadline=$3 i streams=3 procs=1 per restart
    LOAD_PIDS=()
    if [ "$mode" = loaded ]; then streams=$STREAMS; procs=$STREAM_PROCS; fi
    per=$(((streams + procs - 1) / procs))
    for ((i = 0; i < procs; i++)); do
        restart=0
        ((i == 0)) && restart=2.5 # the first process has the reproducer's own frames and restarts its skill
        start frames "$dir/frames-$i.log" "$PY" "$STREAMS_PY" frames --connect "$ENDPOINT" --robot "$ROBOT" \
            --skill "$SKILL" --demos "$WORK/$SKILL.demos.json" --streams "$streams" --first $((i * per)) \
            --count "$per" --hz "$STREAM_HZ" --restart-every "$restart" \
            --seconds $((deadline - $(date +%s) + 600)) --out "$dir/frames-$i.json"
        LOAD_PIDS+=("$STARTED")
    done
    [ "$mode" = loaded ] || return 0
    for ((i = 0; i < SUBSCRIBERS; i++)); do
        start telemetry "$dir/telemetry-$i.log" "$PY" "$STREAMS_PY" telemetry --connect "$ENDPOINT" \
            --robot "$ROBOT" --seconds $((deadline - $(date +%s) + 600)) --out "$dir/telemetry-$i.json"
        LOAD_PIDS+=("$STARTED")
    done
    for ((i = 0; i < TRAININGS; i++)); do
        : >"$dir/train-$i.log"
        train_worker "$i" "$deadline" "$dir/train-$i.log" &
        PIDS+=("$!")
        TRAIN_PIDS+=("$!")
    done
}

# stop_load DIR: the streams and subscribers stop (they write their JSON); the training
# workers start no new round after the deadline and are waited for (bounded).
stop_load() {
    local dir=$1 p
    for p in "${LOAD_PIDS[@]}"; do
        stop_wait "$p" 10
        ((EXIT_CODE == 0)) || fail "a load process (pid $p) exited with $EXIT_CODE; see $dir"
    done
    for p in "${TRAIN_PIDS[@]}"; do
        local i
        for ((i = 0; i < 1200; i++)); do kill -0 "$p" 2>/dev/null || break; sleep 0.25; done
        EXIT_CODE=0
        kill -0 "$p" 2>/dev/null && { stop_wait "$p" 5; fail "a training worker (pid $p) did not finish in 300 s"; }
        wait "$p" 2>/dev/null || EXIT_CODE=$?
        forget "$p"
        ((EXIT_CODE == 0)) || fail "a training failed (worker pid $p); see $dir/train-*.log*"
    done
    TRAIN_PIDS=()
}

# start_loop DIR: joint-sim and the reproducer of $SKILL, writing their statistics into DIR.
start_loop() {
    local dir=$1 prefix
    prefix="skload$$$(basename "$dir")_"
    start joint-sim "$dir/joint-sim.log" "$BIN/skillspring-joint-sim" --robot "$ROBOT" --iox-prefix "$prefix" \
        --start "$START_X" --stats "$dir/joint-sim.stats.json" "${JOINT_ARGS[@]}"
    JOINT_PID=$STARTED
    start reproducer "$dir/reproducer.log" "$BIN/skillspring-reproducer" --robot "$ROBOT" --skill "$SKILL" \
        --iox-prefix "$prefix" --connect "$ENDPOINT" --autostart --stats "$dir/reproducer.stats.json" "${REPRO_ARGS[@]}"
    REPRO_PID=$STARTED
}

# stop_loop DIR: joint-sim first (so that the reproducer's exit adds no missed periods), then
# the reproducer; both must still be up and exit cleanly.
stop_loop() {
    local dir=$1
    stop_wait "$JOINT_PID" 5
    ((EXIT_CODE == 0)) || fail "joint-sim exited with $EXIT_CODE; see $dir/joint-sim.log"
    stop_wait "$REPRO_PID" 5
    ((EXIT_CODE == 0)) || fail "the reproducer exited with $EXIT_CODE; see $dir/reproducer.log"
    if [ ! -s "$dir/joint-sim.stats.json" ] || [ ! -s "$dir/reproducer.stats.json" ]; then
        fail "the loop's statistics are missing in $dir"
    fi
}

# measure SECONDS: waits, checking every second that the services are up (soak.sh replaces
# it to sample memory).
measure() {
    local end=$((SECONDS + $1))
    while ((SECONDS < end)); do
        sleep 1
        if ! { alive trainer "$TRAINER_PID" && alive joint-sim "$JOINT_PID" && alive reproducer "$REPRO_PID"; }; then
            return 0
        fi
    done
}

# run_phase NAME MODE SECONDS: the load (MODE idle or loaded) for WARMUP s, then the loop's
# processes for SECONDS s under it; their statistics and the load's figures in $WORK/NAME.
run_phase() {
    local name=$1 mode=$2 seconds=$3 dir=$WORK/$1
    mkdir -p "$dir"
    TRAIN_PIDS=()
    log "phase $name ($mode): the load for ${WARMUP} s, then the loop for ${seconds} s"
    start_load "$dir" "$mode" $(($(date +%s) + WARMUP + seconds))
    sleep "$WARMUP"
    start_loop "$dir"
    measure "$seconds"
    log "phase $name: stopping (load average $(cut -d' ' -f1-3 /proc/loadavg))"
    stop_loop "$dir"
    stop_load "$dir"
    alive trainer "$TRAINER_PID" || true
}

load_main() {
    local seconds=30 targets=()
    while [ $# -gt 0 ]; do
        case $1 in
            --seconds) seconds=$2; shift 2 ;;
            --keep) KEEP=$2; shift 2 ;;
            --p99-target-us | --missed-target-percent) targets+=("$1" "$2"); shift 2 ;;
            --rt-priority)
                JOINT_ARGS=(--rt-priority "$2")
                REPRO_ARGS=(--rt-priority "$(($2 - 1))")
                shift 2
                ;;
            -h | --help) sed -n '2,15p' "$0"; exit 0 ;;
            *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
        esac
    done
    if ! [[ $seconds =~ ^[0-9]+$ ]] || ((seconds < 1 || seconds > 3600)); then
        echo "--seconds must be 1..3600" >&2
        exit 2
    fi
    trap cleanup EXIT
    trap 'exit 130' INT TERM
    setup
    run_phase idle idle "$seconds"
    run_phase loaded loaded "$seconds"
    echo
    echo "load test: ${seconds} s per phase; loaded = $TRAININGS trainings at once (rounds of K=8, 300 EM iterations on 12 000 samples),"
    echo "$STREAMS frame streams at $STREAM_HZ Hz (3 the reproducer's own; $STREAM_PROCS processes), $SUBSCRIBERS telemetry subscribers; $(nproc) cores"
    "$PY" "$STREAMS_PY" report --phase "idle=$WORK/idle" --phase "loaded=$WORK/loaded" "${targets[@]}" \
        || fail "the report"
    if ((${#FAILED[@]})); then
        printf 'load test: %d failure(s):\n' "${#FAILED[@]}" >&2
        printf '  %s\n' "${FAILED[@]}" >&2
        exit 1
    fi
}

if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then
    load_main "$@"
fi
