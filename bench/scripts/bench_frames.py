#!/usr/bin/env python3
"""bench_frames.py -- a `riskplan bench --json F` run split by frame of the episode (#19).

Usage:
  target/release/riskplan bench --no-sweep --cycles 2000 --json F
  bench/scripts/bench_frames.py F

Prints, for frames 1-3, 4-7, 8-15 and all steady frames (frame 0, the cold solve after
the jump back to the start, is left out as in the bench's percentiles): the full-cycle
latency and the in-process planning time (p50 / p99, Hyndman & Fan type 7 like the
bench), the in-process interior-point and SQP iterations (p50) and the share of plans
within both quality criteria; then which frames the cycles above the overall p99 are
in, each frame's in-process p50 / p99, and a least-squares split of the in-process time
into interior-point iterations, line-search trials, SQP iterations and a constant per
cycle (µs each; the linearisations follow the SQP iterations too closely to separate).
No dependencies beyond Python 3.
"""
import collections
import json
import sys


def pct(a, q):
    a = sorted(a)
    if not a:
        return float('nan')
    h = (len(a) - 1) * q
    i = int(h)
    return a[i] if i + 1 >= len(a) else a[i] + (a[i + 1] - a[i]) * (h - i)


def lstsq(rows, y):
    """Least squares by the normal equations (a handful of unknowns)."""
    n = len(rows[0])
    a = [[sum(r[i] * r[j] for r in rows) for j in range(n)] for i in range(n)]
    b = [sum(r[i] * v for r, v in zip(rows, y)) for i in range(n)]
    for c in range(n):
        p = max(range(c, n), key=lambda k: abs(a[k][c]))
        a[c], a[p], b[c], b[p] = a[p], a[c], b[p], b[c]
        for k in range(n):
            if k != c and a[c][c] != 0:
                f = a[k][c] / a[c][c]
                a[k] = [x - f * z for x, z in zip(a[k], a[c])]
                b[k] -= f * b[c]
    return [b[i] / a[i][i] for i in range(n)]


def main(path):
    d = json.load(open(path))['main']
    frames = d['episode_frames']
    rows = []
    for i, (f, p, q) in enumerate(zip(d['full'], d['inproc'], d['quality'])):
        if f['episode_start']:
            continue
        ok = (q['j1'] - q['j1_ref']) / q['eps_ref'] <= 1 and q['j2'] <= 1.05 * q['j2_ref']
        rows.append(dict(frame=i % frames, lat=f['latency_ns'] / 1e6, inp=p['total_ns'] / 1e6,
                         ipm=p['qp_iterations'], sqp=sum(p['iterations']), trials=p['trials'], ok=ok))
    for lo, hi in [(1, 3), (4, 7), (8, frames - 1), (1, frames - 1)]:
        r = [x for x in rows if lo <= x['frame'] <= hi]
        lat = [x['lat'] for x in r]
        inp = [x['inp'] for x in r]
        print(f"frames {lo}-{hi}: n {len(r)}, full p50 {pct(lat, .5):.2f} p99 {pct(lat, .99):.2f} ms, "
              f"in-process p50 {pct(inp, .5):.2f} p99 {pct(inp, .99):.2f} ms, "
              f"IPM its p50 {pct([x['ipm'] for x in r], .5):.0f}, SQP its p50 {pct([x['sqp'] for x in r], .5):.0f}, "
              f"within both {100 * sum(x['ok'] for x in r) / len(r):.1f} %")
    p99 = pct([x['lat'] for x in rows], .99)
    above = collections.Counter(x['frame'] for x in rows if x['lat'] > p99)
    print('cycles above the full-cycle p99 by frame:', dict(sorted(above.items())))
    by = collections.defaultdict(list)
    for x in rows:
        by[x['frame']].append(x['inp'])
    print('in-process p50 / p99 by frame (ms):',
          ' '.join(f"{k}: {pct(v, .5):.2f} / {pct(v, .99):.2f}" for k, v in sorted(by.items())))
    c = lstsq([[x['ipm'], x['trials'], x['sqp'], 1.0] for x in rows], [1e3 * x['inp'] for x in rows])
    print(f"in-process time per IPM iteration {c[0]:.1f} µs, per trial {c[1]:.1f} µs, "
          f"per SQP iteration {c[2]:.1f} µs, per cycle {c[3]:.0f} µs")


if __name__ == '__main__':
    main(sys.argv[1])
