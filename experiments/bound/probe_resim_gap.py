"""Probe: where the re-simulation burns more than the plan (per stage, by regime)."""
import sys

import numpy as np

from safeacc.bound import compute_bound

res = compute_bound(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
sol, tr = res.solution, res.resim_trace
plan = sol.fuel_g  # per stage (1 s)
env = (tr["fuel_rate_g_s"] * 0.5).reshape(-1, 2).sum(axis=1)[: len(plan)]
v0 = sol.v_mps[:-1]
a = sol.accel_mps2
cls = np.where((v0 == 0) & (a == 0), "held", np.where(v0 < 2, "slip", "moving"))
print(f"plan {plan.sum():.1f} g  resim {env.sum():.1f} g ({env.sum() / plan.sum() - 1:+.2%})")
for c in ("held", "slip", "moving"):
    k = cls == c
    print(f"  {c:7s} stages {k.sum():4d}  plan {plan[k].sum():7.1f}  resim {env[k].sum():7.1f}"
          f"  diff {env[k].sum() - plan[k].sum():+6.1f}")
held = np.flatnonzero(cls == "held")[:8]
for s in held:
    sl = slice(2 * s, 2 * s + 2)
    print("  t", sol.time_s[s], "env v", tr["v_host"][sl], "torque", tr["traction_torque_nm"][sl],
          "fuel", tr["fuel_rate_g_s"][sl], "gear", tr["gear"][sl])
