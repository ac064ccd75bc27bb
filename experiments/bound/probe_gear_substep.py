"""Probe: the stage model with the best gear per 0.1 s sub-step instead of per stage.

If the urban grid error comes from a gear held over a whole 1 s stage, this should move the
1 s result most of the way towards the 0.5 s one (dt 0.5 / dv 0.05: 9.6467)."""
import sys

import numpy as np

import safeacc.bound.dp as dpm
import safeacc.bound.model as model
from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario


def per_substep(truck, v0, a, mass, grade, n_sub, dt_sim):
    v0, a = np.broadcast_arrays(np.asarray(v0, float), np.asarray(a, float))
    shape = v0.shape
    total = np.zeros(v0.size)
    best_gear = None
    for s in range(n_sub):
        vs = v0.reshape(-1) + a.reshape(-1) * s * dt_sim
        f, g = model.transition_fuel(truck, vs, a.reshape(-1), mass, grade, 1, dt_sim)
        total += f
        best_gear = g if best_gear is None else best_gear
    vend = v0.reshape(-1) + a.reshape(-1) * n_sub * dt_sim
    total = np.where(vend >= -1e-12, total, np.inf)
    return total.reshape(shape), np.where(np.isfinite(total), best_gear, 0).reshape(shape)


sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
ref = run_reference(sc)
g = Grid()
p = build_problem(sc, ref, g, ecbf=False)
sol = solve(p, g)
print("per stage gear   ", p.truck.mpg(sol.distance_m, sol.fuel_total_g))
dpm.transition_fuel = per_substep
sol = solve(p, g)
print("per sub-step gear", p.truck.mpg(sol.distance_m, sol.fuel_total_g))
