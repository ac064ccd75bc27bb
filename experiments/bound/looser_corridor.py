"""How much the ECBF bound gains when its corridor is looser than the filtered PID's: the
reference is the PID with a longer time headway (x `scale`), behind the ECBF filter (issue 16,
session 19: is the eco target's 8.83 MPG in town out of reach only for a controller that keeps
within the PID's corridor, or also for one allowed a 1.1x or 1.2x time headway?). Only t_h is
scaled, not the PID's standstill gap (z0 + 5 m), so the corridor grows by less than `scale` (in
town about 1.15x at scale 1.2). The bound's gap is printed as planned (the DP's stages) and as
re-simulated in the env, the latter the one to hold against the eco target's gap rule.

    python experiments/bound/looser_corridor.py [--scenario urban-eval] [--scale 1.0 1.1 1.2]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from safeacc.bound import Grid, compute_bound
from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.envs import Scenario, TruckACCEnv, get_scenario


def looser_bound(scenario: str | Scenario, scale: float, mass_kg: float = 9000.0,
                 grid: Grid | None = None) -> dict:
    """The ECBF bound behind a PID whose time headway is `scale` x the default's (a named
    scenario at `mass_kg`, or a fixed Scenario as it is)."""
    sc = replace(get_scenario(scenario), mass_kg=mass_kg) if isinstance(scenario, str) \
        else scenario
    gains = PIDGains(t_headway_s=PIDGains().t_headway_s * scale)
    ref = PIDController(TruckACCEnv(sc, filter="ecbf"), gains)
    return compute_bound(sc, ref, grid, filter_name="ecbf",
                         scenario_name=scenario if isinstance(scenario, str) else None).as_json()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="urban-eval")
    ap.add_argument("--scale", type=float, nargs="+", default=[1.0, 1.1, 1.2])
    a = ap.parse_args()
    for s in a.scale:
        out = looser_bound(a.scenario, s)
        print(f"{a.scenario} t_h x {s:g}: reference (PID behind ECBF) {out['reference_mpg']:.3f} "
              f"MPG at {out['reference_mean_inrange_gap_m']:.1f} m; ECBF bound {out['mpg']:.3f} "
              f"at {out['mean_inrange_gap_m']:.1f} m planned (re-simulated "
              f"{out['resimulated_mpg']:.3f} at {out['resimulated_mean_inrange_gap_m']:.1f} m, "
              f"{out['resimulated_violations']} violations)", flush=True)


if __name__ == "__main__":
    main()
