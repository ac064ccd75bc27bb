"""Probe: the PID's own trace priced in the bound's stage model vs the env's fuel, per
agent step, split by what the step did (standstill, launch below 5 m/s, braking, other)."""
import sys

import numpy as np

from safeacc.bound import run_reference
from safeacc.bound.model import transition_fuel
from safeacc.envs import get_scenario
from safeacc.truck import TruckModel

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
ref = run_reference(sc)
tm = TruckModel()
v = ref.v_mps
a = np.diff(v) / 0.5
model, gears = transition_fuel(tm, v[:-1], a, 9000.0, 0.0, 5, 0.1, 5)
env = ref.trace["fuel_rate_g_s"] * 0.5
torque = ref.trace["traction_torque_nm"]
bad = ~np.isfinite(model)
print("unrealisable steps", bad.sum())
model = np.where(bad, env, model)
cls = np.where(v[:-1] < 0.05, "standstill",
               np.where(v[:-1] < 5, "below 5 m/s",
                        np.where(torque < 0, "braking", "traction >= 5 m/s")))
print(f"total env {env.sum():.1f} g, model {model.sum():.1f} g "
      f"({model.sum() / env.sum() - 1:+.2%})")
for c in ("standstill", "below 5 m/s", "braking", "traction >= 5 m/s"):
    k = cls == c
    print(f"  {c:18s} steps {k.sum():5d}  env {env[k].sum():7.1f} g  model {model[k].sum():7.1f} g"
          f"  diff {model[k].sum() - env[k].sum():+6.1f} g")
gear_env = ref.trace["gear"]
same = gears[:, 0] == gear_env
print("model's best gear = the PID's gear on", f"{same.mean():.1%}", "of steps")
