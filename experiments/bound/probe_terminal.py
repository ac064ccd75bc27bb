"""Probe: what the terminal condition v(T) >= v_ref(T) costs the bound (free end speed)."""
import sys
from dataclasses import replace

from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "highway-eval")
ref = run_reference(sc)
p = build_problem(sc, ref, Grid())
for label, prob in (("v(T) >= v_ref(T)", p), ("free end speed", replace(p, v_end_min_mps=0.0))):
    sol = solve(prob, Grid())
    print(f"{label:18s} mpg {p.truck.mpg(sol.distance_m, sol.fuel_total_g):.4f}  "
          f"end speed {sol.v_mps[-1]:.1f} (reference {ref.v_mps[-1]:.1f})")
