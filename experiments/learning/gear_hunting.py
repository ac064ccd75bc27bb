"""Where a policy's gear shifts happen on the eval scenarios (9 t, ECBF), next to the PID's:
shifts in and out of sensor range, and "round trips" (a shift undone within `--within` s),
the signature of a gear head hunting between two gears. Measures; changes nothing.

    python experiments/learning/gear_hunting.py CHECKPOINT [CHECKPOINT ...] [--within 10]
"""

from __future__ import annotations

import argparse
from collections import Counter
from typing import Any

import numpy as np
import torch

from safeacc.agents.policy import load_controller
from safeacc.controllers.pid import PIDController
from safeacc.envs.acc import TruckACCEnv
from safeacc.evaluate import policy_env_kwargs
from safeacc.rollout import run_episode
from safeacc.safety import SafetyFilter


def shift_stats(trace: dict[str, np.ndarray], within_s: float) -> dict[str, Any]:
    """Shift counts in / out of range, round trips, and the gear pairs shifted between most."""
    gear, t, in_range = trace["gear"], trace["time_s"], trace["in_range"] > 0.5
    idx = np.flatnonzero(np.diff(gear) != 0) + 1
    steps = np.sign(gear[idx] - gear[idx - 1])
    trips = int(np.sum((steps[1:] == -steps[:-1]) & (t[idx[1:]] - t[idx[:-1]] <= within_s)))
    pairs = Counter(tuple(sorted((int(gear[i - 1]), int(gear[i])))) for i in idx)
    top = pairs.most_common(3)
    return {"shifts": len(idx), "in_range": int(in_range[idx].sum()),
            "out_of_range": int((~in_range[idx]).sum()), "round_trips": trips,
            "top_pairs": ", ".join(f"{a}-{b}: {n}" for (a, b), n in top)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--within", type=float, default=10.0, help="round-trip window [s]")
    a = p.parse_args()
    torch.set_num_threads(1)
    print(f"{'scenario':13s} {'controller':28s} {'MPG':>5s} {'shifts':>6s} {'in rng':>6s} "
          f"{'out rng':>7s} {'trips':>5s}  most shifted pairs")
    for sc in ("highway-eval", "urban-eval"):
        for name in [*a.checkpoints, "PID"]:
            pid = name == "PID"
            kw = {} if pid else policy_env_kwargs(name)  # the action map it was trained with
            env = SafetyFilter(TruckACCEnv(sc, mass_kg=9000.0, **kw))
            ctrl = PIDController(env.unwrapped) if pid else load_controller(name)
            s, trace = run_episode(env, ctrl, seed=0)
            st = shift_stats(trace, a.within)
            print(f"{sc:13s} {name.split('/')[-1][:28]:28s} {s['mpg']:5.2f} {st['shifts']:6d} "
                  f"{st['in_range']:6d} {st['out_of_range']:7d} {st['round_trips']:5d}  "
                  f"{st['top_pairs']}")


if __name__ == "__main__":
    main()
