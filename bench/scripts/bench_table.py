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
A_NAME and B_NAME label the builds (default "before" and "after").
Standard library only.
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


if __name__ == "__main__":
    main()
