"""Probe: a lead at constant speed -> the bound should equal steady cruise (SPEC 9).

The lead holds v for T seconds; the host starts at v (steady state), at the PID's own
equilibrium gap z0 + 5 + 3.7 v (in range), v_set 25. Prints the bound's MPG, the steady-cruise
MPG of the best gear at v (TruckModel.operating_point, a = 0) and their ratio."""
import sys
import tempfile
from pathlib import Path

import numpy as np

from safeacc.bound import Grid, compute_bound, make_scenario
from safeacc.truck import TruckModel

v = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
T = int(sys.argv[2]) if len(sys.argv) > 2 else 600
gap = float(sys.argv[3]) if len(sys.argv) > 3 else 5.0 + 5.0 + 3.7 * v
with tempfile.TemporaryDirectory() as tmp:
    csv = Path(tmp) / "constant.csv"
    csv.write_text("time_s,speed_mps\n" + "".join(f"{t},{v}\n" for t in range(T + 1)))
    sc, name = make_scenario(cycle=str(csv), v_set_mps=25.0, mass_kg=9000.0,
                             initial_gap_m=gap, initial_speed_mps=v)
    res = compute_bound(sc, grid=Grid(), scenario_name="constant")
tm = TruckModel()
gears = np.arange(1, 11)
lo, hi = tm.valid_gear_range(v)
g = gears[(gears >= lo) & (gears <= hi)]
torque = tm.r_w * tm.resistance(v, 9000.0, 0.0)
rate = tm.operating_point(v, g, 9000.0, torque).fuel_rate_g_s
steady = float(tm.mpg(v * T, rate.min() * T))
out = res.as_json()
print(f"v {v} T {T} gap0 {gap:.1f}: bound {out['mpg']:.4f}  steady {steady:.4f} "
      f"(gear {g[np.argmin(rate)]}, {rate.min():.4f} g/s)  ratio {out['mpg'] / steady - 1:+.4%}  "
      f"resim {out['resimulated_mpg']:.4f} viol {out['resimulated_violations']}  "
      f"ref {out['reference_mpg']:.4f}  gears {np.bincount(res.solution.gear.ravel())}")
