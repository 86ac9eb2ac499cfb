#!/usr/bin/env python3
"""ocp2_steps.py -- why OCP2's line search shortens its steps (issue #19).

Usage:
  riskplan --log 'riskplan_service::sqp::level=trace' bench --no-sweep --cycles 300 2> trace.log
  bench/scripts/ocp2_steps.py trace.log

Reads the `OCP2 full step:` trace lines (service/src/sqp/level/machine/diagnose.rs) and
sorts every shortened step (alpha < 1) by what its full step did: J1 over the budget
(by how much, in decades), a position / speed bound exceeded after re-simulation (`pe`,
the Maratos effect of the simulated states), or neither. Plans (the warm stop applies)
and the bench's converged references (it does not) apart. Standard library only.
"""
import collections, math, re, sys

rows = []
for line in open(sys.argv[1]):
    line = re.sub(r"\x1b\[[0-9;]*m", "", line)
    if "OCP2 full step:" not in line:
        continue
    t = line.split("OCP2 full step:")[1].split()
    d = dict(zip(t[0::2], t[1::2]))
    rows.append({k: (v if v in ("true", "false") else float(v)) for k, v in d.items()})

for label, sel in (("plans", "true"), ("references and cold", "false")):
    r = [x for x in rows if x["wstop"] == sel]
    short = [x for x in r if x["alpha"] < 1]
    print(f"{label}: {len(r)} OCP2 iterations, {len(short)} shortened "
          f"({100 * len(short) / max(len(r), 1):.0f} %)")
    print("  step lengths:", sorted(collections.Counter(x["alpha"] for x in r).items(), reverse=True))
    kinds = collections.Counter()
    dec = collections.Counter()
    for x in short:
        over = x["j1_sim"] - x["budget"]
        kinds[("J1 over budget" if over > 0 else "J1 within") + (", pe > 0" if x["pe"] > 0 else "")] += 1
        if over > 0:
            dec[math.floor(math.log10(over))] += 1
            # the model's own error against the budget's room
    print("  full step's cause:", dict(kinds))
    print("  J1 - budget at the full step, log10:", sorted(dec.items()))
    err = [x["j1_sim"] - x["j1_model"] for x in short if x["j1_sim"] > x["budget"]]
    lin = [x["j1_lin"] - x["j1_model"] for x in short if x["j1_sim"] > x["budget"]]
    if err:
        err.sort(); lin.sort()
        med = lambda v: v[len(v) // 2]
        print(f"  J1 model error (sim - model): median {med(err):.2e}, at the QP's states "
              f"(lin - model) median {med(lin):.2e}; budget median {med(sorted(x['budget'] for x in short)):.2e}")
