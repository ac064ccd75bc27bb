"""Does the `eco` reward pay a truck for moving? (experiments/LOG.md, session 9)

An RL run with the eco reward learned to stand still (session 7). This drives, on the training
scenarios at 9 t, a truck that never moves and PID baselines aimed at a fraction of v_set
(the PID runs on an env whose v_set is that fraction; its steps are re-scored at the real
v_set), and prints each one's mean reward per step and its discounted return from the start
(gamma 0.99, the agent's) under candidate eco settings. A reward that pays for moving ranks
them by speed. Run:

    python experiments/eco_standstill.py [--set v_norm_x=1 --set v_norm_x=4,w_v=2.7 ...]
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from eco_calibration import quantities

from safeacc.controllers.pid import PIDController
from safeacc.envs.reward import make_reward
from safeacc.evaluate import make_env
from safeacc.rollout import run_episode

FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)
GAMMA = 0.99


class Stand:
    """Full braking in the gear it is in: the truck never leaves standstill."""

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.array([-1.0, 0.0], dtype=np.float32)


def record(scenario: str, fraction: float) -> dict[str, Any]:
    """One episode (seed 0, 9 t) of a truck aimed at `fraction` x v_set: its reward inputs."""
    v_set = make_env(scenario, mass_kg=9000.0).scenario.v_set_mps
    env = make_env(scenario, mass_kg=9000.0, reward="eco",
                   v_set_mps=max(fraction, 0.01) * v_set)
    ctrl = Stand() if fraction == 0.0 else PIDController(env)
    rows: list[dict[str, Any]] = []
    summary, _ = run_episode(env, ctrl, seed=0, on_step=rows.append)
    keys = ("gap", "in_range", "v_host", "fuel_rate_g_s", "engine_torque_nm", "gear",
            "violations", "collision")
    arrays = {k: np.array([r[k] for r in rows]) for k in keys}
    return {"mpg": summary["mpg"], **arrays, "v_set": v_set, "truck": env.truck,
            "z_sr": env.z_sr, "z0": env.z0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="a candidate eco setting (repeatable)")
    args = p.parse_args()
    candidates = [dict((k, float(v)) for k, v in (kv.split("=") for kv in c.split(",")))
                  for c in args.set] or [{}]
    episodes = {sc: [(f, record(sc, f)) for f in FRACTIONS]
                for sc in ("highway-train", "urban-train")}
    for overrides in candidates:
        reward = make_reward("eco", overrides)
        print(f"eco {overrides or '(shipped)'}")
        for sc, eps in episodes.items():
            for f, e in eps:
                r = reward(quantities(e))
                disc = float(np.sum(r * GAMMA ** np.arange(r.size)))
                print(f"  {sc:13s} {f:4.2f} x v_set: mean v {e['v_host'].mean():5.2f} m/s, "
                      f"MPG {e['mpg']:6.3f}, reward/step {r.mean():.4f}, "
                      f"discounted return {disc:7.2f}, in range {e['in_range'].mean():.2f}")


if __name__ == "__main__":
    main()
