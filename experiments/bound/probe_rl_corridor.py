"""Probe: where the bound leaves the corridor of a filtered RL reference (urban-eval)."""
import numpy as np

from safeacc.bound import Grid, build_problem, run_reference, solve
from safeacc.envs import get_scenario

sc = get_scenario("urban-eval")
ref = run_reference(sc, "rl-ecbf")
print("reference min gap", ref.gap_m.min(), "steps with gap < z0 + 1:", np.sum(ref.gap_m < 6.0))
g = Grid()
p = build_problem(sc, ref, g)
sol = solve(p, g)
lo, hi = p.d_limits()
behind = lo - sol.d_m
k = np.flatnonzero(behind > 0.01)
print("stages behind the reference:", len(k), "max", behind.max())
runs = np.split(k, np.flatnonzero(np.diff(k) > 1) + 1) if len(k) else []
for r in runs[:8]:
    s0, s1 = r[0], r[-1]
    print(f"  t {sol.time_s[s0]:.0f}-{sol.time_s[s1]:.0f} s: max behind {behind[r].max():.1f} m, "
          f"gap_ref {p.gap_ref_m[s0]:.1f}..{p.gap_ref_m[s1]:.1f}, corridor width "
          f"{hi[s0]:.1f}, v_ref {ref.v_mps[int(2 * sol.time_s[s0])]:.1f}, v_lead "
          f"{p.v_lead_mps[s0]:.1f}")
