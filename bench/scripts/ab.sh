#!/usr/bin/env bash
# ab.sh -- run two builds of one command alternately, for before/after figures on a
# shared, noisy machine.
#
# Usage:
#   bench/scripts/ab.sh [-n ROUNDS] [-o OUTDIR] A_EXE B_EXE [ARGS...]
#
# Runs `A_EXE ARGS...` and `B_EXE ARGS...` ROUNDS times (default 2) in the order
# A B B A A B B A ... (each pair's order swapped, so that a drift of the machine's load
# hits both alike) and keeps each run's stdout+stderr in OUTDIR (default ab-out/) as
# A-1.txt, B-1.txt, B-2.txt, A-2.txt, ... In ARGS, `{run}` is replaced by OUTDIR/LABEL-ROUND
# (e.g. `--json {run}.json`). OUTDIR/ab.log records the machine (`lscpu` model name,
# `nproc`), and for every run its UTC start and end, load average and exit code.
# Environment variables pass through to both (e.g. FIT_BENCH_SUMMARY_ONLY=1).
#
# Examples (A = before, B = after; both built with
# `cargo build --release -p riskplan-tools -p riskplan-service`):
#   bench/scripts/ab.sh -n 2 -o ab-bench OLD/target/release/riskplan NEW/target/release/riskplan \
#       bench --no-sweep --cycles 300
#     (`riskplan bench` spawns the `riskplan-service` next to its executable, in its own
#     iceoryx2 prefix and root; summarise with bench/scripts/bench_table.py ab-bench)
#   FIT_BENCH_SUMMARY_ONLY=1 FIT_BENCH_ROUNDS=3 bench/scripts/ab.sh -n 3 -o ab-fit \
#       OLD/target/release/deps/fit-HASH NEW/target/release/deps/fit-HASH --bench
#     (criterion bench binaries: `cargo bench -p riskplan-service --bench fit --no-run`
#     prints their paths)
set -euo pipefail

rounds=2 out=ab-out
while getopts "n:o:h" opt; do
    case "$opt" in
        n) rounds="$OPTARG" ;;
        o) out="$OPTARG" ;;
        *) sed -n '2,/^set -euo/p' "$0" | sed '$d'; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
[[ $# -ge 2 ]] || { echo "usage: $0 [-n ROUNDS] [-o OUTDIR] A_EXE B_EXE [ARGS...]" >&2; exit 2; }
a="$1" b="$2"; shift 2
for exe in "$a" "$b"; do [[ -x "$exe" ]] || { echo "$exe: not an executable" >&2; exit 2; }; done
mkdir -p "$out"
log="$out/ab.log"
{
    echo "machine: $(lscpu | sed -n 's/^Model name: *//p' | head -1), nproc $(nproc)"
    echo "A: $a"
    echo "B: $b"
    echo "args: $*"
    echo "rounds: $rounds, order A B B A ..."
} > "$log"

run() {  # run LABEL EXE ROUND
    local label="$1" exe="$2" round="$3" base="$out/$1-$3"
    local args=() arg
    for arg in "${@:4}"; do args+=("${arg//\{run\}/$base}"); done
    local start load rc=0
    start="$(date -u +%FT%TZ)" load="$(cut -d' ' -f1-3 /proc/loadavg)"
    "$exe" "${args[@]}" > "$base.txt" 2>&1 || rc=$?
    echo "$label-$round start $start end $(date -u +%FT%TZ) load $load -> $(cut -d' ' -f1-3 /proc/loadavg) rc $rc" | tee -a "$log"
}

for ((i = 1; i <= rounds; i++)); do
    if ((i % 2)); then
        run A "$a" "$i" "$@"; run B "$b" "$i" "$@"
    else
        run B "$b" "$i" "$@"; run A "$a" "$i" "$@"
    fi
done
