#!/usr/bin/env python3
"""ocp1_start.py -- how far the warm OCP1's start is from the converged optimum (#19).

Usage:
    riskplan --log 'riskplan_service::sqp::level=trace,riskplan_service::sqp::two_level=debug' \
        bench --no-sweep --cycles 300 --json F.json > F.log 2>&1
    bench/scripts/ocp1_start.py F.log F.json

Each in-process cycle traces its converged reference, then its plan (one `cycle
summary` line each, 2 per cycle); the `OCP1 point start` / `OCP1 point end` lines
carry OCP1's iterate (accelerations, steering commands, node speeds and positions).
For the steady cycles it prints, for the plans that fail J1 <= J1_ref + eps and for
those that pass (all, frames 1-7, frames 8+), the medians / p90 of the distance of the
start (the same for the plan and its reference) and of the plan's OCP1 end from the
reference's OCP1 optimum: `dv` the largest node speed difference (m/s), `da` / `dd`
the 2-norms of the acceleration / steering-command differences, `ds` the path length
difference (m), `lat` the largest distance of the optimum's nodes from the other path
(m); then the start's source (`warm OCP1 start` line: the shifted OCP1 or OCP2 plan),
its J1 above the optimum (in eps) and the SQP iterations of plan and reference.
"""
import collections
import json
import math
import re
import statistics as S
import sys


def pct(a, p):
    a = sorted(a)
    k = (len(a) - 1) * p / 100
    f = int(k)
    c = min(f + 1, len(a) - 1)
    return a[f] + (a[c] - a[f]) * (k - f)


def point(line):
    d = {}
    for key in 'a d v x y'.split():
        m = re.search(r' %s ([-\d.e,]+)' % key, line)
        d[key] = [float(z) for z in m.group(1).split(',')]
    return d


def parse(seg):
    starts = [point(l) for l in seg if 'OCP1 point start' in l]
    ends = [point(l) for l in seg if 'OCP1 point end' in l]
    j1s = [float(re.search(r' j1 (\S+)', l).group(1)) for l in seg if 'OCP1 step:' in l]
    conv = [l for l in seg if 'Risk converged' in l]
    src = [l.split('-> ')[-1].strip() for l in seg if 'warm OCP1 start' in l]
    it = int(re.search(r'at it (\d+)', conv[-1]).group(1)) if conv else None
    j1_end = float(re.search(r'j1 (\S+)', conv[-1]).group(1)) if conv else None
    return dict(start=starts[-1] if starts else None, end=ends[-1] if ends else None,
                j1s=j1s, it=it, j1_end=j1_end, src=src[-1] if src else None)


def arclength(p):
    return sum(math.hypot(p['x'][i] - p['x'][i - 1], p['y'][i] - p['y'][i - 1])
               for i in range(1, len(p['x'])))


def lateral(p, q):
    best = 0.0
    pts = list(zip(p['x'], p['y']))
    for qx, qy in zip(q['x'], q['y']):
        m = math.inf
        for (ax, ay), (bx, by) in zip(pts, pts[1:]):
            dx, dy = bx - ax, by - ay
            ll = dx * dx + dy * dy
            t = 0 if ll == 0 else max(0, min(1, ((qx - ax) * dx + (qy - ay) * dy) / ll))
            m = min(m, math.hypot(ax + t * dx - qx, ay + t * dy - qy))
        best = max(best, m)
    return best


def diff(p, q):
    return dict(
        dv=max(abs(a - b) for a, b in zip(p['v'], q['v'])),
        da=math.sqrt(sum((a - b) ** 2 for a, b in zip(p['a'], q['a']))),
        dd=math.sqrt(sum((a - b) ** 2 for a, b in zip(p['d'], q['d']))),
        ds=abs(arclength(p) - arclength(q)),
        lat=lateral(p, q))


def main(log, js):
    quality = json.load(open(js))['main']['quality']
    segs = [[]]
    for line in open(log):
        if 'cycle summary' in line:
            segs.append([])
        elif ('OCP1 point' in line or 'OCP1 step:' in line or 'Risk converged' in line
              or 'warm OCP1 start' in line):
            segs[-1].append(line)
    rows = []
    for i, q in enumerate(quality):
        if q['episode_start'] or 2 * i + 1 >= len(segs):
            continue
        ref, plan = parse(segs[2 * i]), parse(segs[2 * i + 1])
        if None in (ref['start'], ref['end'], plan['end'], ref['j1_end']):
            continue
        ex = (q['j1'] - q['j1_ref']) / q['eps_ref']
        j1_start = ref['j1s'][0] if ref['j1s'] else ref['j1_end']
        rows.append(dict(fr=i % 16, fail=ex > 1, start=diff(ref['start'], ref['end']),
                         plan=diff(plan['end'], ref['end']), src=ref['src'],
                         above=(j1_start - ref['j1_end']) / q['eps_ref'],
                         pit=plan['it'], rit=ref['it']))
    fails = collections.Counter(r['fr'] for r in rows if r['fail'])
    print(len(rows), 'steady cycles traced; J1 fails by frame', sorted(fails.items()))
    groups = [('J1 fails', [r for r in rows if r['fail']]),
              ('passes', [r for r in rows if not r['fail']]),
              ('passes, frames 1-7', [r for r in rows if not r['fail'] and r['fr'] <= 7]),
              ('passes, frames 8+', [r for r in rows if not r['fail'] and r['fr'] > 7])]
    for name, g in groups:
        if not g:
            continue
        src = collections.Counter(r['src'] for r in g)
        print('%s (%d): start from %s; start J1 above the optimum p50 %.1f eps; '
              'SQP its plan p50 %g, reference p50 %g' % (
                  name, len(g), dict(src), S.median(r['above'] for r in g),
                  S.median(r['pit'] for r in g), S.median(r['rit'] for r in g)))
        for key in ['dv', 'da', 'dd', 'ds', 'lat']:
            a = [r['start'][key] for r in g]
            b = [r['plan'][key] for r in g]
            print('  %-3s start - optimum p50 %7.3g p90 %7.3g | plan - optimum p50 %7.3g p90 %7.3g'
                  % (key, pct(a, 50), pct(a, 90), pct(b, 50), pct(b, 90)))


if __name__ == '__main__':
    main(sys.argv[1], sys.argv[2])
