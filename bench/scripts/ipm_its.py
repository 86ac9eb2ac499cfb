#!/usr/bin/env python3
"""ipm_its.py -- interior-point iterations per subproblem and step lengths from a trace (#19).

Usage:
  target/release/riskplan --log 'riskplan_service::sqp::riccati=trace' \
      bench --no-sweep --cycles 160 --no-reference 2> t.log
  bench/scripts/ipm_its.py t.log

Each subproblem solve of the Riccati interior-point method starts with a trace line
`riccati ipm it 0 ...`; its iteration count is the last `it N` before the next start.
Prints the number of solves, their iterations (sum, mean, histogram) and the quantiles
of the step lengths `alpha` of the `riccati ipm step:` lines.
"""
import collections
import re
import sys

its, cur, alphas = [], None, []
for line in open(sys.argv[1], errors='replace'):
    m = re.search(r'riccati ipm it (\d+) ', line)
    if m:
        i = int(m.group(1))
        if i == 0 and cur is not None:
            its.append(cur)
        cur = i
    m = re.search(r'riccati ipm step: .*alpha ([0-9.eE+-]+)', line)
    if m:
        alphas.append(float(m.group(1)))
if cur is not None:
    its.append(cur)
if not its:
    sys.exit('no `riccati ipm it` trace lines')
print(f"{len(its)} solves, {sum(its)} iterations, mean {sum(its) / len(its):.2f}")
print('iterations: solves', dict(sorted(collections.Counter(its).items())))
if alphas:
    a = sorted(alphas)
    q = {p: a[min(len(a) - 1, int(p * len(a)))] for p in (0.1, 0.25, 0.5, 0.75, 0.9)}
    print('step length quantiles', {k: round(v, 3) for k, v in q.items()},
          f"below 0.5: {100 * sum(x < 0.5 for x in a) / len(a):.1f} %")
