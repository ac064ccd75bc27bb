"""Probe: sizes of the d grid per stage (corridor vs reach cap) on a scenario."""
import sys

import numpy as np

from safeacc.bound import Grid, build_problem, run_reference
from safeacc.bound.dp import StageTables, reachable_cap
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "highway-eval")
ref = run_reference(sc)
g = Grid()
p = build_problem(sc, ref, g, ecbf=False)
tab = StageTables(p, g)
cap = reachable_cap(p, tab)
lo, hi = p.d_limits()
top = np.maximum(np.minimum(hi, cap + 2 + 4 * g.dd_m), 0)
print("stages", p.n_stages, "nv", tab.nv, "K", len(tab.k), "feasible frac",
      np.isfinite(tab.fuel).mean())
print("mean top", top.mean(), "max", top.max(), "frac cap-limited", (cap + 4 < hi).mean())
for q in (0.1, 0.25, 0.5, 0.75, 0.9):
    print(q, np.quantile(top, q))
inr = p.gap_ref_m <= 350
print("in range frac", inr.mean(), "top in range", top[inr].mean(), "out", top[~inr].mean())
