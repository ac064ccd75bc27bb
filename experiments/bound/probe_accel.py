"""Probe: histogram of the optimum's accelerations and gears (is the control range used?)."""
import sys
from dataclasses import replace

import numpy as np

from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1])
g = replace(Grid(), dv_mps=float(sys.argv[2]) if len(sys.argv) > 2 else 0.1)
ref = run_reference(sc)
p = build_problem(sc, ref, g, ecbf=False)
sol = solve(p, g)
a = sol.accel_mps2
print("mpg", p.truck.mpg(sol.distance_m, sol.fuel_total_g))
edges = [-4, -3, -2, -1.5, -1, -0.5, -0.2, 0.0, 0.2, 0.5, 1.0, 1.5, 2.01]
h, _ = np.histogram(a, edges)
for lo, hi, c in zip(edges[:-1], edges[1:], h, strict=True):
    print(f"  [{lo:5.1f},{hi:5.1f}) {c}")
print("a max", a.max(), "a min", a.min(), "at max", (np.abs(a - g.a_max_mps2) < 1e-9).sum())
print("gear counts", np.bincount(sol.gear.ravel(), minlength=11)[1:])
print("a==0 share", np.mean(np.abs(a) < 1e-9))
