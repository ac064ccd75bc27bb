"""Probe: does the optimum chatter (pulse and glide)? Share of stages in fuel cut, sign
changes of the acceleration, time-weighted fuel by operating regime; per grid."""
import sys
from dataclasses import replace

import numpy as np

from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
ref = run_reference(sc)
for g in (Grid(), replace(Grid(), dv_mps=0.05), Grid().halved()):
    p = build_problem(sc, ref, g, ecbf=False)
    sol = solve(p, g)
    a, f = sol.accel_mps2, sol.fuel_g / g.dt_s
    moving = sol.v_mps[:-1] > 2.0
    flips = np.sum(np.diff(np.sign(np.round(a, 6))) != 0)
    mpg = p.truck.mpg(sol.distance_m, sol.fuel_total_g)
    shifts = np.sum(np.diff(sol.gear.ravel()) != 0)
    print(f"grid {g.dt_s}/{g.dv_mps}/{g.dd_m}: mpg {mpg:.4f}"
          f"  fuel-cut share (moving) {np.mean(f[moving] < 1e-9):.3f}"
          f"  a>0.3 share {np.mean(a[moving] > 0.3):.3f}"
          f"  |a|<0.05 share {np.mean(np.abs(a[moving]) < 0.05):.3f}"
          f"  accel sign flips per 100 s {flips / (len(a) * g.dt_s) * 100:.1f}"
          f"  shifts per 100 s {shifts / (len(a) * g.dt_s) * 100:.1f}")
