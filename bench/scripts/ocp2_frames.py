#!/usr/bin/env python3
"""ocp2_frames.py -- where the warm OCP2's iterations go, by frame of the episode (#19).

Usage:
  riskplan --log 'riskplan_service::sqp::two_level=trace,riskplan_service::sqp::level=trace' \
      bench --no-sweep --cycles 320 2> trace.log
  bench/scripts/ocp2_frames.py trace.log [EPISODE_FRAMES]

Reads, per solve, the `warm OCP2 start:` debug line (own shifted plan, a blend, or
OCP1's solution), the `Steering it` trace lines (IPM iterations, step length, whether
the iterate was infeasible) and the `OCP2 path:` line (service/src/sqp/two_level/
diagnose.rs: distance of the start from the end point per fifth of the horizon). The
bench solves each cycle twice, the converged reference first, then the plan: only the
plans are counted. Prints per frame the OCP2 iterations, the shortened ones, the ones
started infeasible and the trailing run of those (the restoration tail), IPM iterations
per OCP2 QP, J2 of the start over J2 of the end, the start's distance per fifth, and
the start types. Standard library only.
"""
import collections, re, statistics, sys

ANSI = re.compile(r"\x1b\[[0-9;]*m")


def solves(path):
    """Each solve's messages, ended by its `cycle summary` line."""
    cur = []
    for line in open(path):
        line = ANSI.sub("", line).rstrip("\n")
        if "riskplan_service" not in line or ": " not in line:
            continue
        msg = line.split(": ", 1)[1]
        cur.append(msg)
        if msg.startswith("cycle summary"):
            yield cur
            cur = []


def one(block):
    d = {"start": "own", "its": [], "path": None}
    for m in block:
        if m.startswith("warm OCP2 start"):
            t = re.search(r"theta ([\d.]+)", m)
            d["start"] = "blend " + t.group(1) if t else "ocp1"
        elif m.startswith("Steering it"):
            g = lambda k: re.search(k + r" (\S+)", m).group(1)
            d["its"].append((int(g("qp")), float(g("alpha")), float(g("viol"))))
        elif m.startswith("OCP2 path"):
            j2 = re.search(r"start j1 \S+ j2 (\S+) end j1 \S+ j2 (\S+)", m)
            dist = re.search(r"dist (\S+)", m).group(1)
            d["path"] = (float(j2.group(1)) / float(j2.group(2)), [float(x) for x in dist.split(",")])
    return d


def main():
    ep = int(sys.argv[2]) if len(sys.argv) > 2 else 16
    blocks = list(solves(sys.argv[1]))
    plans = [one(b) for b in blocks[1::2]]
    med = statistics.median
    print("frame n its short infeas trail ipm/qp J2s/J2e dist(0-9,..,40-N) starts")
    for f in range(1, ep):
        rows = [p for i, p in enumerate(plans) if i % ep == f and p["path"]]
        if not rows:
            continue
        its = [len(p["its"]) for p in rows]
        short = [sum(a < 1 for _, a, _ in p["its"]) for p in rows]
        infeas = [sum(v > 1e-6 for _, _, v in p["its"]) for p in rows]

        def trail(p):
            k = len(p["its"])
            while k > 0 and p["its"][k - 1][2] > 1e-6:
                k -= 1
            return len(p["its"]) - k

        qp = [q for p in rows for q, _, _ in p["its"]]
        dist = [med([p["path"][1][j] for p in rows]) for j in range(5)]
        starts = collections.Counter(p["start"] for p in rows)
        print(
            f"{f:5d} {len(rows):3d} {statistics.mean(its):4.1f} {statistics.mean(short):5.2f}"
            f" {statistics.mean(infeas):6.2f} {statistics.mean([trail(p) for p in rows]):5.2f}"
            f" {statistics.mean(qp):6.2f} {med([p['path'][0] for p in rows]):7.2f} "
            + ",".join(f"{x:.2f}" for x in dist)
            + " " + " ".join(f"{k}:{v}" for k, v in sorted(starts.items()))
        )


if __name__ == "__main__":
    main()
