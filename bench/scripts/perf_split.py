#!/usr/bin/env python3
"""perf_split.py -- where a warm planning cycle's samples go, by part (#19).

Usage:
  perf record -F 2500 --call-graph dwarf,32768 -o perf.data \
      target/release/riskplan bench --no-sweep --cycles 300 --no-reference
  perf script -i perf.data > perf.txt
  bench/scripts/perf_split.py perf.txt [ROOT] [EXCLUDE]

Counts the samples whose call chain contains ROOT (a substring of a frame, default
`Planner4plan`, i.e. `Planner::plan`), leaving out those with a frame matching the regex
EXCLUDE (e.g. `TwoLevelSolver5solve17h` for the cold solves of the episode starts). Each
sample is counted once, in the innermost frame that matches one of the groups below
(IPM factorisation / solve / residuals / the rest of the IPM, the subproblem's fill, the
linearisation's sensitivities and risk, line-search trials, the shift); then the leaf
symbols and the inclusive counts by frame.
"""
import sys, re, collections
path = sys.argv[1]; EXC = sys.argv[3] if len(sys.argv) > 3 else None; root = sys.argv[2] if len(sys.argv) > 2 else 'Planner4plan'
def samples():
    cur = None
    for line in open(path, errors='replace'):
        if not line.strip():
            if cur: yield cur
            cur = None; continue
        if not line.startswith('\t') and not line.startswith(' ' * 8):
            cur = [] ; continue
        parts = line.strip().split(None, 1)
        if cur is not None and len(parts) == 2: cur.append(parts[1])
    if cur: yield cur
def short(s):
    s = re.sub(r' \(inlined\)$', '', s)
    m = re.match(r'_ZN(.*)17h[0-9a-f]{16}E', s)
    if m:
        body = m.group(1); names = []; i = 0
        while i < len(body):
            j = i
            while j < len(body) and body[j].isdigit(): j += 1
            if j == i: break
            n = int(body[i:j]); names.append(body[j:j+n]); i = j + n
        s = '::'.join(names[-3:])
    return s[:110]
# category: first frame from the leaf whose text matches
cats = [
 ('ipm.factor', r'riccati6factor|factor_with|Factor6factor|ldl_psd|ldlt|m_column|ltd_row|ldl_column|ldlt_column|^stage$'),
 ('ipm.fsolve', r'Factor5solve|solve_n<|costate'),
 ('ipm.residual', r'residuals|residual<|newton_residual|refine'),
 ('ipm.other', r'riccati3ipm|RiccatiQp|riccati5stage|max_step|barrier_terms|sherman|finish_direction|newton_rhs|initialize|precompute'),
 ('sub.fill', r'RiccatiSubproblem|fill_|gauss_newton|budget|subproblem'),
 ('lin.sens', r'interval_step|rk4_step_sens|sens_interval'),
 ('lin.risk', r'linearize.*|residuals_at|value_gradient|fill_rows'),
 ('trial', r'simulate_evaluate|simulate_linearize|trial'),
 ('shift', r'shift'),
]
cre = [(n, re.compile(p)) for n, p in cats]
leaf = collections.Counter(); cat = collections.Counter(); anc = collections.Counter()
tot = 0; alls = 0
for s in samples():
    alls += 1
    if not any(root in f for f in s): continue
    if EXC and any(re.search(EXC, f) for f in s): continue
    tot += 1
    leaf[short(s[0])] += 1
    c = 'other'
    for f in s:
        if root in f: break
        hit = [n for n, r in cre if r.search(f)]
        if hit: c = hit[0]; break
    # broad category by outermost known solver frame
    cat[c] += 1
    seen = set()
    for f in s:
        if root in f: break
        k = short(f)
        if k not in seen: seen.add(k); anc[k] += 1
print(f'samples {alls}, under {root}: {tot}')
print('--- categories (innermost match)')
for k, v in cat.most_common(): print(f'{100*v/tot:6.1f}%  {v:6d}  {k}')
print('--- leaf')
for k, v in leaf.most_common(45): print(f'{100*v/tot:6.1f}%  {k}')
print('--- inclusive')
for k, v in anc.most_common(90): print(f'{100*v/tot:6.1f}%  {k}')
