"""Probe: where the plan leaves the corridor (d < margin_ref or d > z_ref - z0 - margin)."""
import sys
from dataclasses import replace

import numpy as np

from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1])
lam = float(sys.argv[2]) if len(sys.argv) > 2 else 20.0
ref = run_reference(sc)
p = replace(build_problem(sc, ref, Grid(), ecbf=False), penalty_g_per_m=lam)
sol = solve(p, Grid())
lo, hi = p.d_limits()
below = lo - sol.d_m
above = sol.d_m - hi
for name, v in (("behind ref", below), ("too close", above)):
    k = np.flatnonzero(v > 1e-6)
    print(name, len(k), "max", v.max(), "at t", sol.time_s[np.argmax(v)] if len(k) else None)
    for j in k[:12]:
        print(f"  t {sol.time_s[j]:.0f} d {sol.d_m[j]:.3f} v {sol.v_mps[j]:.2f} "
              f"v_ref {ref.v_mps[int(round(sol.time_s[j] / 0.5))]:.2f} "
              f"gap_ref {p.gap_ref_m[j]:.1f}")
print("mpg", p.truck.mpg(sol.distance_m, sol.fuel_total_g), "value", sol.value_g,
      "fuel", sol.fuel_total_g)
