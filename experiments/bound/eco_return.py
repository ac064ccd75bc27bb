"""Does the eco reward pay for the bound's fuel? (issue 16, session 22)

    python experiments/bound/eco_return.py [--scenarios highway-eval urban-eval] [--mass 9000]
        [--k1 0.2] [--k2 5.0] [--reward-set KEY=VALUE ...]

On each eval scenario at `--mass`, scored by the eco reward (SPEC 4) in the same env: the PID
as Table 2 runs it (unfiltered) and behind the ECBF, the "headway" map's law a = 0 with the
economy gearbox behind the ECBF (where every residual learner starts), and the ECBF bound
(`safeacc bound --filter ecbf`: the DP on the filtered PID's corridor) re-simulated behind the
same filter. If the bound earns little more eco return than a = 0, the reward itself leaves
a learner little to find however well it learns; if much more, the shortfall is the learner's.
`--reward-set` re-weights the eco reward (e.g. `fuel_norm_g_s=20`: a steeper fuel price).
Measures the eval scenarios and never selects or tunes anything (prints only).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

import numpy as np

from safeacc.bound import Grid, compute_bound
from safeacc.bound.reference import env_filter
from safeacc.bound.resim import TrajectoryTracker
from safeacc.controllers.pid import PIDController
from safeacc.envs import Scenario, TruckACCEnv, get_scenario
from safeacc.rollout import run_episode


class ZeroAction:
    """a = 0 for torque and gear change: the "headway" map's law."""

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.zeros(2, dtype=np.float32)


def rows(scenario: str | Scenario, mass_kg: float, gains: tuple[float, float],
         grid: Grid | None = None, weights: dict[str, float] | None = None
         ) -> list[tuple[str, dict]]:
    """(label, episode summary) of the four controllers on one scenario (a named one at
    `mass_kg`, or a fixed Scenario as it is), eco reward (re-weighted by `weights`)."""
    sc = (replace(get_scenario(scenario), mass_kg=mass_kg) if isinstance(scenario, str)
          else scenario)
    filt = env_filter("ecbf", gains)
    eco: dict[str, Any] = {"reward": "eco", "reward_weights": weights or None}
    out = []
    env = TruckACCEnv(sc, **eco)
    out.append(("PID (unfiltered)", run_episode(env, PIDController(env))[0]))
    env = TruckACCEnv(sc, **eco, filter=filt)
    out.append(("PID behind ECBF", run_episode(env, PIDController(env))[0]))
    env = TruckACCEnv(sc, **eco, filter=filt, action_map="headway", shift="economy")
    out.append(("a = 0 (headway, economy)", run_episode(env, ZeroAction())[0]))
    plan = compute_bound(sc, "pid", grid, filter_name="ecbf", resim=False,
                         ecbf_gains=gains).solution
    env = TruckACCEnv(sc, **eco, filter=filt)
    out.append(("ECBF bound, re-simulated", run_episode(env, TrajectoryTracker(env, plan))[0]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["highway-eval", "urban-eval"])
    p.add_argument("--mass", type=float, default=9000.0)
    p.add_argument("--k1", type=float, default=0.2)
    p.add_argument("--k2", type=float, default=5.0)
    p.add_argument("--reward-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an eco reward weight (repeatable)")
    a = p.parse_args(argv)
    weights = {k: float(v) for k, v in (kv.split("=", 1) for kv in a.reward_set)}
    for name in a.scenarios:
        print(f"{name} at {a.mass:g} kg, ECBF K = [{a.k1:g}, {a.k2:g}], eco reward "
              f"{weights or '(default weights)'}")
        print(f"  {'controller':28s} {'return':>9s} {'- a=0 /step':>11s} {'MPG':>6s} "
              f"{'gap m':>6s} {'violations':>10s} {'collisions':>10s}")
        got = rows(name, a.mass, (a.k1, a.k2), weights=weights)
        base = dict(got)["a = 0 (headway, economy)"]["episode_return"]
        for label, s in got:
            per_step = (s["episode_return"] - base) / s["agent_steps"]
            print(f"  {label:28s} {s['episode_return']:9.1f} {per_step:+11.4f} "
                  f"{s['mpg']:6.3f} {s['mean_inrange_gap_m']:6.1f} {int(s['violations']):10d} "
                  f"{int(s['collisions']):10d}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
