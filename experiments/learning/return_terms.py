"""Where an episode's return comes from: its reward split into the terms of equations (17) /
(18) (or eco's), for the PID and policy checkpoints on the eval scenarios at 9 t, as Table 2
runs them (the PID unfiltered, the policies behind the ECBF). Why the rl-ecbf policies earn
less of the paper reward than the PID (issue 16's acceptance): which term they lose.

    python experiments/learning/return_terms.py pid src/safeacc/data/checkpoints/rl-ecbf_seed*.pt
        [--reward paper|eco] [--scenarios highway-eval urban-eval]

Every reward variant is linear in its `w_*` weights, so term k is the variant with every
other `w_*` weight set to 0 (the other settings kept); the terms add up to the return.
Each term pays at most its weight per step it applies to (w_v out of range, w_z and w_os in
range, the rest always), so a second table gives what each term left on the table (its
shortfall): the return is the best-possible sum minus the shortfalls (and the penalties).
`--seed 10000` with a training scenario gives a validation episode's draws, but scored as
Table 2 runs (a policy behind the default ECBF K = [0.2, 5], the PID unfiltered): for a run
trained behind other gains or reward weights that is not what `safeacc select` scored it on
(experiments/learning/pid_validation.py gives the PID behind the run's own filter).
Measures; never selects.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safeacc.envs.reward import VARIANTS, Reward, StepQuantities
from safeacc.evaluate import make_controller, make_env, policy_env_kwargs
from safeacc.rollout import run_episode


class TermRecorder:
    """Stands in for an env's Reward: returns the same reward and sums each w_* term."""

    def __init__(self, reward: Reward) -> None:
        self.reward = reward
        self.fn = VARIANTS[reward.name][0]
        self.keys = [k for k in reward.weights if k.startswith("w_")]
        self.sums: dict[str, float] = defaultdict(float)
        self.steps: dict[str, float] = defaultdict(float)  # steps each term applied to

    def __call__(self, q: StepQuantities) -> np.ndarray:
        w = dict(self.reward.weights)
        n_all = float(q.in_range.size)
        n_in = float(np.sum(q.in_range))
        applies = {"w_v": n_all - n_in, "w_z": n_in, "w_os": n_in}  # the rest: every step
        for k in self.keys:
            alone = {**w, **{j: 0.0 for j in self.keys if j != k}}
            self.sums[k] += float(np.sum(self.fn(q, alone)))
            self.steps[k] += applies.get(k, n_all)
        r = self.reward(q)
        self.sums["penalties"] += float(np.sum(r - self.fn(q, w)))
        return r

    def shortfalls(self) -> dict[str, float]:
        """What each w_* term earned less than its weight on every step it applied to."""
        return {k: self.reward.weights[k] * self.steps[k] - self.sums[k] for k in self.keys}

    def to_dict(self) -> dict[str, Any]:
        return self.reward.to_dict()


def table2_setup(controller: str, scenario: str, reward: str = "paper") -> tuple[Any, Any]:
    """(env, controller) as Table 2 runs them: "pid" unfiltered in the default env, a policy
    checkpoint behind the ECBF with its own env settings; `reward` scores the episode."""
    pid = controller == "pid"
    env = make_env(scenario, filter=None if pid else "ecbf", reward=reward,
                   **({} if pid else policy_env_kwargs(controller)))
    return env, make_controller("pid" if pid else "rl", env, None if pid else Path(controller))


def episode_terms(controller: str, scenario: str, reward: str = "paper", seed: int = 0
                  ) -> dict[str, float]:
    """The return of one episode and its terms, then each term's shortfall (keys
    "short_<term>"); `controller` is "pid" or a policy checkpoint."""
    env, ctrl = table2_setup(controller, scenario, reward)
    core = env.unwrapped.core
    core.reward = rec = TermRecorder(core.reward)
    s, _ = run_episode(env, ctrl, seed=seed)
    return {"return": float(s["episode_return"]), "mpg": float(s["mpg"]),
            "gap": float(s["mean_inrange_gap_m"]), **rec.sums,
            **{f"short_{k}": v for k, v in rec.shortfalls().items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", help='"pid" or policy checkpoints')
    p.add_argument("--reward", default="paper", choices=sorted(VARIANTS))
    p.add_argument("--scenarios", nargs="+", default=["highway-eval", "urban-eval"])
    p.add_argument("--seed", type=int, default=0, help="episode seed (10000+: validation)")
    a = p.parse_args()
    torch.set_num_threads(1)
    for sc in a.scenarios:
        rows = {c: episode_terms(c, sc, a.reward, a.seed) for c in a.controllers}
        first = next(iter(rows.values()))
        keys = [k for k in first if k not in ("return", "mpg", "gap")
                and not k.startswith("short_")]
        short = [k for k in first if k.startswith("short_")]
        print(f"\n{sc} ({a.reward} reward): return and its terms; MPG; mean in-range gap [m]")
        print(f"{'controller':34s} {'return':>8s} " + " ".join(f"{k:>9s}" for k in keys)
              + f" {'MPG':>6s} {'gap':>6s}")
        for c, r in rows.items():
            print(f"{Path(c).name[:34]:34s} {r['return']:8.1f} "
                  + " ".join(f"{r[k]:9.1f}" for k in keys) + f" {r['mpg']:6.2f} {r['gap']:6.1f}")
        print("shortfall of each term (its weight x the steps it applied to, minus its sum)")
        print(f"{'controller':34s} " + " ".join(f"{k[6:]:>9s}" for k in short))
        for c, r in rows.items():
            print(f"{Path(c).name[:34]:34s} " + " ".join(f"{r[k]:9.1f}" for k in short))


if __name__ == "__main__":
    main()
