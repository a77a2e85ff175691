#!/usr/bin/env bash
# Soak test (not in CI): deploy/load.sh's loaded phase for M minutes (the trainings repeated
# round after round as they finish, bounded), the resident memory of the trainer, reproducer
# and joint-sim sampled every 10 s from /proc/PID/status: VmRSS, and RssAnon, its anonymous
# part (heap, stacks; the rest is mostly the binary's own pages, read in as code first runs),
# then the growth of both from the first sample after start-up (--settle seconds after the
# loop started, 60 by default) to the last, their band and trend, and the loop's figures over
# the whole run. Memory is reported, never asserted: the exit code is non-zero only when
# something failed to run.
# usage: deploy/soak.sh [--minutes M (10)] [--settle S (60)] [--keep DIR] [--rt-priority P (joint-sim's)]
set -euo pipefail
# shellcheck source=deploy/load.sh
source "$(dirname "${BASH_SOURCE[0]}")/load.sh"

SAMPLE_EVERY=10
SETTLE=60
RSS_LOG=""

rss_kib() { # PID: its VmRSS and RssAnon in KiB, or "- -" when it is gone
    awk '/^VmRSS:/ { rss = $2 } /^RssAnon:/ { anon = $2 }
        END { if (rss == "") print "- -"; else print rss, anon }' "/proc/$1/status" 2>/dev/null || echo - -
}

# measure SECONDS (replaces load.sh's): a row of RSS every SAMPLE_EVERY s (of the wall clock),
# the services checked every second.
measure() {
    local begun=$SECONDS row next=$SAMPLE_EVERY
    printf '%8s %22s %22s %22s\n' "t (s)" "trainer rss/anon (MiB)" "reproducer rss/anon" "joint-sim rss/anon"
    while ((SECONDS - begun < $1)); do
        sleep 1
        if ! { alive trainer "$TRAINER_PID" && alive joint-sim "$JOINT_PID" && alive reproducer "$REPRO_PID"; }; then
            return 0
        fi
        if ((SECONDS - begun >= next)); then
            row="$next $(rss_kib "$TRAINER_PID") $(rss_kib "$REPRO_PID") $(rss_kib "$JOINT_PID")"
            echo "$row" >>"$RSS_LOG"
            awk '{ printf "%8d %13.1f / %6.1f %13.1f / %6.1f %13.1f / %6.1f\n", $1, $2 / 1024, $3 / 1024, $4 / 1024, $5 / 1024, $6 / 1024, $7 / 1024 }' <<<"$row"
            next=$((next + SAMPLE_EVERY))
        fi
    done
}

# summarise RSS_LOG: per process and column, the first sample at or after --settle, the last,
# their difference, the band between, and the least-squares trend over those samples (MiB per
# 10 min): the trainer's EM buffers swing it by 10 MiB between samples, so two samples alone
# can show a growth or a shrinkage that the trend does not.
summarise() {
    awk -v settle="$SETTLE" '
        BEGIN { split("trainer reproducer joint-sim", name, " ") }
        $1 < settle { next }
        !have { have = 1; t0 = $1; for (p = 2; p <= 7; p++) { first[p] = $p; lo[p] = $p; hi[p] = $p } }
        {
            tl = $1; n++; st += $1; stt += $1 * $1
            for (p = 2; p <= 7; p++) {
                last[p] = $p
                if ($p == "-") { gone[p] = 1; continue }
                if ($p < lo[p]) lo[p] = $p
                if ($p > hi[p]) hi[p] = $p
                sy[p] += $p; sty[p] += $1 * $p
            }
        }
        END {
            if (!have) { print "  no sample after the settling time"; exit }
            printf "  %-11s %-5s %12s %12s %12s %8s %18s %14s\n", "process", "", "at " t0 " s", "at " tl " s", "growth", "(%)", "band", "trend /10 min"
            for (p = 2; p <= 7; p++) {
                what = (p % 2 == 0) ? "rss" : "anon"
                who = (p % 2 == 0) ? name[p / 2] : ""
                if (gone[p]) { printf "  %-11s %-5s (gone)\n", who, what; continue }
                d = last[p] - first[p]
                den = n * stt - st * st
                slope = den > 0 ? (n * sty[p] - st * sy[p]) / den : 0
                printf "  %-11s %-5s %8.1f MiB %8.1f MiB %+8.2f MiB %+7.2f %% %7.1f-%6.1f MiB %+9.2f MiB\n", who, what, first[p] / 1024, last[p] / 1024, d / 1024, 100 * d / first[p], lo[p] / 1024, hi[p] / 1024, slope * 600 / 1024
            }
        }' "$1"
}

soak_main() {
    local minutes=10
    while [ $# -gt 0 ]; do
        case $1 in
            --minutes) minutes=$2; shift 2 ;;
            --settle) SETTLE=$2; shift 2 ;;
            --keep) KEEP=$2; shift 2 ;;
            --rt-priority) JOINT_ARGS=(--rt-priority "$2"); shift 2 ;;
            -h | --help) sed -n '2,10p' "$0"; exit 0 ;;
            *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
        esac
    done
    if ! [[ $minutes =~ ^[0-9]+$ && $SETTLE =~ ^[0-9]+$ ]] || ((minutes < 1 || minutes > 600)); then
        echo "--minutes must be 1..600 and --settle a number of seconds" >&2
        exit 2
    fi
    trap cleanup EXIT
    trap 'exit 130' INT TERM
    setup
    RSS_LOG=$WORK/rss.txt
    : >"$RSS_LOG"
    run_phase soak loaded $((minutes * 60))
    echo
    echo "soak: ${minutes} min of the load ($TRAININGS trainings at once, repeated; $STREAMS streams at $STREAM_HZ Hz;" \
        "$SUBSCRIBERS telemetry subscribers), RSS every ${SAMPLE_EVERY} s; growth from t = ${SETTLE} s to the end:"
    summarise "$RSS_LOG"
    echo
    "$PY" "$STREAMS_PY" report --phase "soak=$WORK/soak" || fail "the report"
    if ((${#FAILED[@]})); then
        printf 'soak: %d failure(s):\n' "${#FAILED[@]}" >&2
        printf '  %s\n' "${FAILED[@]}" >&2
        exit 1
    fi
}

soak_main "$@"
