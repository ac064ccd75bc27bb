"""Calibrating the `eco` reward (SPEC 4): does more MPG mean more return on a sweep of
controllers that follow inside the headway band?

Drives a sweep of PID baselines (time headways and gap gains) on the eval scenarios (9 t, no
filter), records each step's reward inputs once, then re-scores every episode under candidate
eco settings and prints the rank agreement (Kendall's tau) between MPG and return. Run:

    python experiments/eco_calibration.py [--set w_fe=1.0 --set z_excess_m=350 ...]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.stats import kendalltau

from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.envs.reward import StepQuantities, make_reward
from safeacc.evaluate import make_env
from safeacc.rollout import run_episode

HEADWAYS = (1.5, 2.0, 2.5, 3.0, 3.3)
GAP_GAINS = (0.02, 0.04, 0.08)


def record(scenario: str, gains: PIDGains) -> dict[str, Any]:
    """One PID episode: its MPG and every step's reward inputs."""
    env = make_env(scenario, reward="eco")
    rows: list[dict[str, Any]] = []
    summary, _ = run_episode(env, PIDController(env, gains), seed=0, on_step=rows.append)
    keys = ("gap", "in_range", "v_host", "fuel_rate_g_s", "engine_torque_nm", "gear",
            "violations", "collision")
    arrays = {k: np.array([r[k] for r in rows]) for k in keys}
    return {"mpg": summary["mpg"], "z_ir": summary["mean_inrange_gap_m"], **arrays,
            "v_set": env.scenario.v_set_mps, "truck": env.truck, "z_sr": env.z_sr, "z0": env.z0}


def quantities(ep: dict[str, Any]) -> StepQuantities:
    te = ep["engine_torque_nm"]
    d_te = np.abs(np.diff(te, prepend=te[0]))
    gear = ep["gear"]
    d_gear = np.abs(np.diff(gear, prepend=1))
    tm = ep["truck"]
    return StepQuantities(ep["gap"], ep["in_range"].astype(bool), ep["v_host"], ep["v_set"],
                          ep["fuel_rate_g_s"], d_te, d_gear, ep["violations"] > 0,
                          ep["collision"].astype(bool), ep["z_sr"], tm.fuel_max_g_s,
                          tm.peak_engine_torque_nm, ep["z0"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="a candidate setting (repeatable: every candidate is scored)")
    p.add_argument("--quiet", action="store_true", help="only the tau lines")
    args = p.parse_args()
    candidates = [dict((k, float(v)) for k, v in (kv.split("=") for kv in c.split(",")))
                  for c in args.set] or [{}]
    episodes = {sc: [(th, kp, record(sc, replace(PIDGains(), t_headway_s=th, kp_gap=kp)))
                     for th in HEADWAYS for kp in GAP_GAINS]
                for sc in ("highway-eval", "urban-eval")}
    for overrides in candidates:
        reward = make_reward("eco", overrides)
        for sc, eps in episodes.items():
            mpg = [e["mpg"] for _, _, e in eps]
            ret = [float(reward(quantities(e)).sum()) for _, _, e in eps]
            tau = kendalltau(mpg, ret).statistic
            print(f"{sc}: Kendall tau(MPG, return) = {tau:+.3f} over {len(eps)} PIDs "
                  f"({overrides})")
            if args.quiet:
                continue
            for (th, kp, e), r in sorted(zip(eps, ret, strict=True),
                                         key=lambda x: x[0][2]["mpg"]):
                print(f"  t_h {th:3.1f} kp {kp:.2f}: MPG {e['mpg']:.3f} return {r:8.1f} "
                      f"Z_ir {e['z_ir']:5.1f} m")


if __name__ == "__main__":
    main()
