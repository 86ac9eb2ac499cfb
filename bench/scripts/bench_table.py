#!/usr/bin/env python3
"""bench_table.py -- summarise `riskplan bench` outputs collected by ab.sh.

Usage:
    bench/scripts/bench_table.py OUTDIR [A_NAME B_NAME]

Reads OUTDIR/A-*.txt and OUTDIR/B-*.txt (the text `riskplan bench` prints; see
bench/scripts/ab.sh) and OUTDIR/ab.log, and prints Markdown: one row per run (UTC start,
load average, the main run's p50 / p99 of the full-cycle latency, of the service's
OCP1+OCP2, of the in-process planning and the in-process fit, the raw one-point round
trip's p50 / p99, the statuses and the SQP / interior-point iterations per cycle), then
the median over the runs of each build and the ratio B / A of those medians.
A_NAME and B_NAME label the builds (default "before" and "after"). If the runs wrote
`--json {run}.json` (see ab.sh), it also prints each run's means over the steady cycles
(episode starts left out) and their per-round ratios, and the total SQP and
interior-point iterations of the runs (the work, which should not differ between
builds that compute the same thing). Standard library only.
"""
import re
import statistics
import sys
from pathlib import Path

ROWS = [  # (key, label in the bench's table)
    ("lat", "latency state -> trajectory"),
    ("svc_ocp", "service: OCP1+OCP2"),
    ("svc_fit", "service: fit"),
    ("inproc", "(2) in-process planning"),
    ("inproc_fit", "in-process: fit"),
    ("ipc_wait", "IPC + waiting (lat - svc)"),
    ("raw1", "(1) raw round trip, 1 point"),
]


def parse(path):
    text = path.read_text()
    main = text.split("\nsweep", 1)[0]  # the main run only
    r = {}
    for key, label in ROWS:
        m = re.search(r"^\s*" + re.escape(label) + r"\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)", main, re.M)
        if m:
            n, _mn, p50, _p90, p99 = m.groups()
            r[key] = (float(p50), float(p99))
            r.setdefault("n", int(n))
    m = re.search(r"^statuses: ([^;]*);", main, re.M)
    r["statuses"] = m.group(1).strip() if m else "?"
    m = re.search(r"^SQP iterations per cycle: OCP1 p50 (\d+) p99 (\d+) max \d+; OCP2 p50 (\d+) p99 (\d+)", main, re.M)
    r["sqp"] = "{} / {}; {} / {}".format(*m.groups()) if m else "?"
    m = re.search(r"interior-point iterations p50 (\d+) p99 (\d+)", main)
    r["ipm"] = "{} / {}".format(*m.groups()) if m else "?"
    m = re.search(r"in-process statuses: (.*)$", main, re.M)
    r["inproc_statuses"] = m.group(1).strip() if m else "?"
    return r


def main():
    if len(sys.argv) not in (2, 4):
        sys.exit(__doc__)
    out = Path(sys.argv[1])
    names = {"A": "before", "B": "after"}
    if len(sys.argv) == 4:
        names = {"A": sys.argv[2], "B": sys.argv[3]}
    log = {}
    if (out / "ab.log").exists():
        for line in (out / "ab.log").read_text().splitlines():
            m = re.match(r"^([AB]-\d+) start (\S+) end \S+ load (\S+ \S+ \S+) ->", line)
            if m:
                log[m.group(1)] = (m.group(2), m.group(3))
    runs = {"A": [], "B": []}
    for path in sorted(out.glob("[AB]-*.txt"), key=lambda p: log.get(p.stem, ("", ""))[0]):
        runs[path.stem[0]].append((path.stem, parse(path)))
    f = lambda v: f"{v[0]:.2f} / {v[1]:.2f}" if v else "-"
    g = lambda v: f"{v[0]:.1f} / {v[1]:.1f}" if v else "-"
    print("| run | UTC start | load | latency p50 / p99 (ms) | service OCP1+OCP2 p50 / p99 | in-process planning p50 / p99 | in-process fit p50 / p99 | IPC + waiting p50 / p99 (µs) | raw 1 pt p50 / p99 (µs) | statuses (service) | SQP its OCP1 p50 / p99; OCP2 | IPM its p50 / p99 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    allruns = sorted(runs["A"] + runs["B"], key=lambda x: log.get(x[0], ("", ""))[0])
    for stem, r in allruns:
        when, load = log.get(stem, ("?", "?"))
        label = f"{names[stem[0]]}-{stem.split('-')[1]}"
        print(f"| {label} | {when[11:19] if len(when) > 19 else when} | {load.split()[0] if load != '?' else '?'} | {f(r.get('lat'))} | {f(r.get('svc_ocp'))} | {f(r.get('inproc'))} | {f(r.get('inproc_fit'))} | {g(r.get('ipc_wait'))} | {g(r.get('raw1'))} | {r['statuses']} | {r['sqp']} | {r['ipm']} |")
    print()
    print(f"Medians over the runs ({len(runs['A'])} {names['A']}, {len(runs['B'])} {names['B']}) and the ratio {names['B']} / {names['A']}:")
    print()
    print(f"| figure | {names['A']} p50 | {names['B']} p50 | ratio | {names['A']} p99 | {names['B']} p99 | ratio |")
    print("|---|---|---|---|---|---|---|")
    for key, label in ROWS:
        va = [r[key] for _, r in runs["A"] if key in r]
        vb = [r[key] for _, r in runs["B"] if key in r]
        if not va or not vb:
            continue
        cells = []
        for i in (0, 1):
            ma, mb = statistics.median(v[i] for v in va), statistics.median(v[i] for v in vb)
            cells.append((ma, mb, mb / ma if ma else float("nan")))
        unit = "µs" if key in ("ipc_wait", "raw1") else "ms"
        print(f"| {label} ({unit}) | {cells[0][0]:.3f} | {cells[0][1]:.3f} | {cells[0][2]:.3f} | {cells[1][0]:.3f} | {cells[1][1]:.3f} | {cells[1][2]:.3f} |")
    # the rounds' own ratios (ab.sh runs A-i and B-i next to each other)
    a_by, b_by = dict(runs["A"]), dict(runs["B"])
    rounds = sorted({s.split("-")[1] for s in a_by if "B-" + s.split("-")[1] in b_by}, key=int)
    if rounds:
        print()
        print(f"Per round (A-i and B-i ran next to each other): {names['B']} / {names['A']} p50, median [min-max] over {len(rounds)} rounds:")
        print()
        print("| figure | p50 ratio | p99 ratio |")
        print("|---|---|---|")
        for key, label in ROWS:
            rs = [[b_by["B-" + i][key][j] / a_by["A-" + i][key][j] for i in rounds
                   if key in a_by["A-" + i] and key in b_by["B-" + i] and a_by["A-" + i][key][j]] for j in (0, 1)]
            if rs[0]:
                print(f"| {label} | {statistics.median(rs[0]):.3f} [{min(rs[0]):.2f}-{max(rs[0]):.2f}] | {statistics.median(rs[1]):.3f} [{min(rs[1]):.2f}-{max(rs[1]):.2f}] |")

    means(out, names)


def means(out, names):
    import json
    stats = {}
    for path in sorted(out.glob("[AB]-*.json")):
        d = json.load(open(path))["main"]
        full = [c for c in d["full"] if not c["episode_start"]]
        inproc = [c for c in d["inproc"] if not c["episode_start"]]
        m = lambda xs: statistics.mean(xs) / 1e6 if xs else float("nan")
        stats[path.stem] = {
            "latency (ms)": m([c["latency_ns"] for c in full]),
            "service OCP1+OCP2 (ms)": m([c["ocp1_ns"] + c["ocp2_ns"] for c in full]),
            "service fit (ms)": m([c["fit_ns"] for c in full if c["fit_ns"]]),
            "IPC + waiting (µs)": 1e3 * m([c["ipc_wait_ns"] for c in full]),
            "in-process planning (ms)": m([c["total_ns"] for c in inproc]),
            "in-process fit (ms)": m([c["fit_ns"] for c in inproc]),
            "work": (sum(sum(c["iterations"]) for c in full),
                     sum(sum(c["iterations"]) for c in inproc),
                     sum(c["qp_iterations"] for c in inproc)),
        }
    if not stats:
        return
    print()
    print("Means over the steady cycles (from the runs' JSON); work = SQP iterations of the service's answers, of the in-process cycles, and the in-process interior-point iterations, summed over the run:")
    print()
    keys = [k for k in next(iter(stats.values())) if k != "work"]
    print("| run | " + " | ".join(keys) + " | work |")
    print("|---" * (len(keys) + 2) + "|")
    for stem, r in sorted(stats.items(), key=lambda x: (x[0].split("-")[1].zfill(4), x[0])):
        label = f"{names[stem[0]]}-{stem.split('-')[1]}"
        print(f"| {label} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + f" | {' / '.join(map(str, r['work']))} |")
    rounds = sorted({s.split("-")[1] for s in stats if "A-" + s.split("-")[1] in stats and "B-" + s.split("-")[1] in stats}, key=int)
    if rounds:
        print()
        print(f"| mean, {names['B']} / {names['A']} | per round, median [min-max] | medians of the runs |")
        print("|---|---|---|")
        for k in keys:
            rs = [stats["B-" + i][k] / stats["A-" + i][k] for i in rounds]
            pooled = statistics.median(stats["B-" + i][k] for i in rounds) / statistics.median(stats["A-" + i][k] for i in rounds)
            print(f"| {k} | {statistics.median(rs):.3f} [{min(rs):.2f}-{max(rs):.2f}] | {pooled:.3f} |")


if __name__ == "__main__":
    main()
