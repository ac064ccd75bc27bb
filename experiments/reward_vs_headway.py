"""How the paper's reward trades gap against fuel: the PID baseline at several time headways.

Shorter headways raise the episode return (the in-range gap term) and lower MPG, so an agent
that maximises this reward is pulled away from the MPG the evaluation reports. Run:

    python experiments/reward_vs_headway.py [--filter ecbf|none] [--headways 3.7,2.5,1.5]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.evaluate import make_env
from safeacc.rollout import run_episode


def sweep(scenario: str, headways: list[float], safety: str = "ecbf") -> list[dict[str, float]]:
    """PID episodes on `scenario` (9 t eval settings) for each time headway."""
    rows = []
    for t_h in headways:
        env = make_env(scenario, filter="ecbf" if safety == "ecbf" else None)
        ctrl = PIDController(env.unwrapped, replace(PIDGains(), t_headway_s=t_h))
        s, _ = run_episode(env, ctrl, seed=0)
        rows.append({"t_h": t_h, "return": s["episode_return"], "mpg": s["mpg"],
                     "gap": s["mean_inrange_gap_m"]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--filter", choices=("ecbf", "none"), default="ecbf")
    ap.add_argument("--headways", default="3.7,2.5,1.5")
    args = ap.parse_args()
    headways = [float(x) for x in args.headways.split(",")]
    print(f"{'scenario':<14}{'t_h s':>7}{'return':>9}{'MPG':>8}{'Z_ir m':>8}")
    for sc in ("highway-eval", "urban-eval"):
        for r in sweep(sc, headways, args.filter):
            print(f"{sc:<14}{r['t_h']:>7.1f}{r['return']:>9.0f}{r['mpg']:>8.3f}{r['gap']:>8.1f}")


if __name__ == "__main__":
    main()
