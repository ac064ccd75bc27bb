"""Probe: the optimum behind a lead at constant 12 m/s -- pulse and glide?"""
import tempfile
from pathlib import Path

import numpy as np

from safeacc.bound import Grid, compute_bound, make_scenario

v, T = 12.0, 600
with tempfile.TemporaryDirectory() as tmp:
    csv = Path(tmp) / "constant.csv"
    csv.write_text("time_s,speed_mps\n" + "".join(f"{t},{v}\n" for t in range(T + 1)))
    sc, _ = make_scenario(cycle=str(csv), v_set_mps=25.0, mass_kg=9000.0,
                          initial_gap_m=10 + 3.7 * v, initial_speed_mps=v)
    res = compute_bound(sc, grid=Grid(), resim=False)
sol = res.solution
s = slice(200, 260)
print("t   ", sol.time_s[s].astype(int))
print("v   ", np.round(sol.v_mps[s], 1))
print("a   ", np.round(sol.accel_mps2[s], 1))
print("g/s ", np.round(sol.fuel_g[s], 2))
print("gear", sol.gear[s, 0])
print("gap ", np.round(sol.gap_m[s], 1))
tm = res.problem.truck
for g in (8, 9, 10):
    lo, hi = tm.valid_gear_range(v)
    print("gear", g, "valid at 12 m/s:", bool(lo <= g <= hi))
