#!/usr/bin/env bash
# paper_results.sh -- the paper cases' results at full precision, for before/after checks.
#
# Usage:
#   bench/scripts/paper_results.sh BIN_DIR > results.txt
#   bench/scripts/paper_results.sh --compare BEFORE.txt AFTER.txt
#
# BIN_DIR holds a release `riskplan` (e.g. target/release after
# `cargo build --release -p riskplan-tools -p riskplan-service`). For each paper case
# 1-3 it runs
#   riskplan plan --case N --objective paper --out DIR   (points -> fit -> OCP1 -> OCP2,
#                                      default settings, the paper's J2)
#   riskplan points --case N --out pts.csv
#   riskplan fit --case N pts.csv --out map.json [--spacing 1] [--method fixed_point]
# and prints, one `key value` per line, everything in the written JSON files that is
# not a time: for each level (risk = OCP1, steering = OCP2) J1, J2, J1*, epsilon, SQP
# iterations per level, statuses, KKT, violation, the winning seed, and a SHA-256 of the
# trajectory's bits; for each fit (plan's map, and `fit` at the default knots, at 1 m
# knots, and the paper's fixed point at 1 m knots) status, Newton/CG iterations,
# products, objective, KKT residual and a SHA-256 of the coefficients' bits. Floats are
# printed as `%.17e` (enough digits to identify the double) followed by the exact hex.
# Two outputs are bit-identical iff `diff` finds nothing; `--compare` prints every line
# that differs with the largest relative difference of its numbers (the #17 criterion
# is bit-identical or within 1e-12 relative).
#
# Needs bash, python3 (standard library only). Timings are not printed (they vary).
# Writes only to a temporary directory, removed at exit.
set -euo pipefail

if [[ "${1:-}" == "--compare" ]]; then
    [[ $# -eq 3 ]] || { echo "usage: $0 --compare BEFORE.txt AFTER.txt" >&2; exit 2; }
    exec python3 - "$2" "$3" <<'PY'
import sys, re
def load(p):
    d = {}
    for line in open(p):
        line = line.rstrip("\n")
        if not line or line.startswith("#"):
            continue
        k, _, v = line.partition(" ")
        d[k] = v
    return d
a, b = load(sys.argv[1]), load(sys.argv[2])
num = re.compile(r"[-+]?(?:\d+\.\d*|\d+)(?:[eE][-+]?\d+)?")
same = diff = 0
worst = 0.0
for k in sorted(set(a) | set(b)):
    va, vb = a.get(k), b.get(k)
    if va == vb:
        same += 1
        continue
    diff += 1
    rel = None
    if va is not None and vb is not None:
        # compare the decimal fields only (the hex repeats them exactly)
        na = [float(x) for x in num.findall(re.sub(r"0x\S+", "", va))]
        nb = [float(x) for x in num.findall(re.sub(r"0x\S+", "", vb))]
        if len(na) == len(nb) and na:
            rel = max(abs(x - y) / max(abs(x), abs(y), 1e-300) for x, y in zip(na, nb))
            worst = max(worst, rel)
    print(f"{k}\n  before {va}\n  after  {vb}" + (f"\n  max relative difference {rel:.3e}" if rel is not None else ""))
print(f"# {same} lines identical, {diff} differ" + (f"; largest relative difference of the numeric ones {worst:.3e}" if diff else ""))
sys.exit(1 if diff else 0)
PY
fi

[[ $# -eq 1 ]] || { echo "usage: $0 BIN_DIR  |  $0 --compare BEFORE.txt AFTER.txt" >&2; exit 2; }
BIN="$1/riskplan"
[[ -x "$BIN" ]] || { echo "$BIN: not an executable" >&2; exit 2; }
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

dump() {  # dump LABEL FILE...: print the JSON files' non-time results
    python3 - "$@" <<'PY'
import sys, json, hashlib, struct
label, files = sys.argv[1], sys.argv[2:]
def f(x):
    x = float(x)
    return f"{x:.17e} {x.hex()}"
def bits(values):
    h = hashlib.sha256()
    for v in values:
        h.update(struct.pack("<d", float(v)))
    return h.hexdigest()[:16]
def flat(v):
    if isinstance(v, list):
        for e in v:
            yield from flat(e)
    else:
        yield v
for path in files:
    d = json.load(open(path))
    fmt = d.get("format")
    if fmt == "risk-map/1":
        r = d["fit"]
        p = f"{label}.fit"
        print(f"{p}.method {r['method']}")
        print(f"{p}.status {r['status']}")
        print(f"{p}.order {d['order'][0]},{d['order'][1]} coefficients {len(d['coefficients'])}x{len(d['coefficients'][0])} lambda {f(d['lambda'])}")
        print(f"{p}.points_used {r['points_used']} skipped {r['points_skipped']}")
        print(f"{p}.iterations {r['iterations']} cg {r.get('cg_iterations')} products {r.get('products')}")
        print(f"{p}.objective {f(r['objective'])}")
        print(f"{p}.kkt_residual {f(r['kkt_residual'])}")
        print(f"{p}.coefficients_sha256 {bits(flat(d['coefficients']))}")
    elif fmt == "risk-trajectory/1":
        s = d["solver"]
        p = f"{label}.{d['stage']}"
        for k in ("j1", "j2", "j1_star", "epsilon"):
            print(f"{p}.{k} {f(d[k])}")
        print(f"{p}.sqp_iterations {s['iterations'][0]} {s['iterations'][1]}")
        print(f"{p}.status {s['status'][0]} {s['status'][1]}")
        print(f"{p}.kkt {f(s['kkt'][0])} {f(s['kkt'][1])}")
        print(f"{p}.violation {f(s['violation'][0])} {f(s['violation'][1])}")
        seed = s.get("seed") or {}
        print(f"{p}.seed index {seed.get('index')} warm {seed.get('warm')} steering {seed.get('steering')} accel {seed.get('accel')} rollout_j1 {f(seed['rollout_j1']) if 'rollout_j1' in seed else None} solved {s.get('seeds_solved')}")
        keys = [k for k in ("t", "x", "y", "phi", "v", "delta", "a", "delta_s") if k in d]
        print(f"{p}.trajectory_sha256 {bits(v for k in keys for v in d[k])} ({','.join(keys)})")
    else:
        sys.exit(f"{path}: unknown format {fmt}")
PY
}

echo "# paper_results.sh: riskplan $("$BIN" --version 2>/dev/null | awk '{print $NF}')"
for n in 1 2 3; do
    d="$TMP/case$n"
    # the paper's J2 (the default `drive` objective is not the paper's); a binary from
    # before the switch has no flag and only the paper's J2
    obj=(--objective paper)
    "$BIN" plan --help | grep -q -- --objective || obj=()
    "$BIN" plan --case "$n" "${obj[@]}" --out "$d/plan" > "$d.plan.log" 2>&1 || { cat "$d.plan.log" >&2; exit 1; }
    dump "case$n.plan" "$d"/plan/*.map.json "$d"/plan/*.risk.json "$d"/plan/*.steering.json
    "$BIN" points --case "$n" --out "$d/pts.csv" > /dev/null
    "$BIN" fit --case "$n" "$d/pts.csv" --out "$d/fit_default.json" > /dev/null
    "$BIN" fit --case "$n" "$d/pts.csv" --spacing 1 --out "$d/fit_1m.json" > /dev/null
    "$BIN" fit --case "$n" "$d/pts.csv" --spacing 1 --method fixed_point --out "$d/fit_1m_fp.json" > /dev/null
    dump "case$n.fit_default" "$d/fit_default.json"
    dump "case$n.fit_1m" "$d/fit_1m.json"
    dump "case$n.fit_1m_fixed_point" "$d/fit_1m_fp.json"
done
