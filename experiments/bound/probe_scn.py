"""Probe: the bound on a named scenario (optionally: grid scale, ecbf on/off, mass)."""
import argparse
import json

from safeacc.bound import Grid, compute_bound, make_scenario

ap = argparse.ArgumentParser()
ap.add_argument("scenario")
ap.add_argument("--half", type=int, default=0, help="halve the grid this many times")
ap.add_argument("--filter", default=None)
ap.add_argument("--mass", type=float, default=None)
ap.add_argument("--cycle", default=None)
ap.add_argument("--v-set", type=float, default=None)
ap.add_argument("--dd", type=float, default=None)
ap.add_argument("--dv", type=float, default=None)
ap.add_argument("--dt", type=float, default=None)
ap.add_argument("--amax", type=float, default=None)
ap.add_argument("--margin", type=float, default=1.0)
ap.add_argument("--margin-ref", type=float, default=0.0)
ap.add_argument("--omega", type=float, default=0.5)
ap.add_argument("--out", default=None)
a = ap.parse_args()
g = Grid()
for _ in range(a.half):
    g = g.halved()
kw = {k: v for k, v in (("dd_m", a.dd), ("dv_mps", a.dv), ("dt_s", a.dt), ("a_max_mps2", a.amax))
      if v is not None}
from dataclasses import replace  # noqa: E402

g = replace(g, **kw)
sc, name = make_scenario(a.scenario, cycle=a.cycle, mass_kg=a.mass, v_set_mps=a.v_set)
res = compute_bound(sc, grid=g, filter_name=a.filter, margin_z0_m=a.margin,
                    margin_ref_m=a.margin_ref, omega=a.omega, scenario_name=name)
out = res.as_json()
if a.out:
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)
keys = ["mpg", "reference_mpg", "gain_vs_reference", "reference_mpg_in_dp_model", "dp_model_bias",
        "resimulated_mpg", "resimulated_vs_dp", "resimulated_violations", "resimulated_min_gap_m",
        "resimulated_interventions", "resimulated_max_behind_reference_m",
        "resimulated_max_speed_over_v_set_mps", "ecbf_resimulated_mpg", "ecbf_resimulated_vs_dp",
        "ecbf_resimulated_interventions", "min_gap_m",
        "mean_inrange_gap_m", "reference_mean_inrange_gap_m", "max_corridor_violation_m",
        "max_ecbf_violation_mps2", "value_g", "fuel_kg", "states_x_controls", "dp_rate_per_s",
        "grid", "wall_s", "wall_breakdown_s"]
print(json.dumps({k: out.get(k) for k in keys}))
