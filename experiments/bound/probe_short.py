"""Probe: the bound on a short cycle (hwfet, v_set 25), timing and key figures."""
import json
import sys
import time

from safeacc.bound import Grid, compute_bound, make_scenario

cycle = sys.argv[1] if len(sys.argv) > 1 else "hwfet"
v_set = float(sys.argv[2]) if len(sys.argv) > 2 else 25.0
ecbf = (sys.argv[3] != "noecbf") if len(sys.argv) > 3 else True
sc, name = make_scenario(cycle=cycle, v_set_mps=v_set, mass_kg=9000.0)
t0 = time.perf_counter()
res = compute_bound(sc, grid=Grid(), ecbf=ecbf, scenario_name=name)
out = res.as_json()
keys = ["mpg", "reference_mpg", "gain_vs_reference", "reference_mpg_in_dp_model", "dp_model_bias",
        "resimulated_mpg", "resimulated_vs_dp", "resimulated_violations", "resimulated_min_gap_m",
        "resimulated_interventions", "resimulated_max_behind_reference_m", "min_gap_m",
        "mean_inrange_gap_m", "reference_mean_inrange_gap_m", "max_corridor_violation_m",
        "max_ecbf_violation_mps2", "value_g", "fuel_kg", "states_x_controls", "dp_rate_per_s",
        "wall_breakdown_s"]
print(json.dumps({k: out[k] for k in keys}, indent=1))
