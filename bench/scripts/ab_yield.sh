#!/usr/bin/env bash
# ab_yield.sh -- the background fit's yield to the cycle (`[cycle] fit_yield_ms`) off and
# on, alternately, with one build.
#
# Usage:
#   bench/scripts/ab_yield.sh [-n ROUNDS] [-c CYCLES] [-o OUTDIR] BIN_DIR [ARGS...]
#
# BIN_DIR holds a release `riskplan` and `riskplan-service` (`cargo build --release -p
# riskplan-tools -p riskplan-service`). Runs `riskplan bench --no-sweep --cycles CYCLES
# (default 500) --no-reference ARGS...` with `--fit-yield-ms 0` (A, the fit runs beside
# the plan) and with the default (B), in the order A B B A per round (ROUNDS, default
# 1), and keeps each report in OUTDIR (default ab-yield/) as A-1.txt, B-1.txt, ... with
# the load average and UTC time of each run in OUTDIR/ab.log. Compare `service:
# OCP1+OCP2` with `in-process: OCP1+OCP2` and the `latency state -> trajectory` rows.
set -euo pipefail

rounds=1 cycles=500 out=ab-yield
while getopts "n:c:o:h" opt; do
    case "$opt" in
        n) rounds=$OPTARG ;;
        c) cycles=$OPTARG ;;
        o) out=$OPTARG ;;
        *) sed -n '2,15p' "$0"; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
[[ $# -ge 1 ]] || { sed -n '2,15p' "$0"; exit 2; }
bin=$1
shift
mkdir -p "$out"
for ((r = 1; r <= rounds; r++)); do
    for label in A B B A; do
        if [[ $label == A ]]; then yield=(--fit-yield-ms 0); else yield=(); fi
        n=$(ls "$out" | grep -c "^$label-" || true)
        file="$out/$label-$((n + 1)).txt"
        echo "$label-$((n + 1)) start $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)" >>"$out/ab.log"
        "$bin/riskplan" bench --no-sweep --cycles "$cycles" --no-reference "${yield[@]}" "$@" >"$file" 2>&1
        echo "$label-$((n + 1)) end $(date -u +%FT%TZ) exit $?" >>"$out/ab.log"
    done
done
echo "reports in $out/"
