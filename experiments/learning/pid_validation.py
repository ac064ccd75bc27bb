"""The PID baseline on the validation episodes `safeacc select` scores a run with (issue 16):
the same env block (reward, filter, scenarios with their random draws) and seeds.

    python experiments/learning/pid_validation.py RUN_OR_CHECKPOINT [--episodes 3]

Prints mean MPG, return and in-range gap over the episodes, as `safeacc select` does for a
checkpoint, so a run's validation can be read against the baseline's without touching the eval
scenarios. The PID shifts itself (shift="agent") even for a run trained with the economy
gearbox, as in Tables 2-3.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.vector import TruckACCVecEnv
from safeacc.rollout import run_episode
from safeacc.selection import VALIDATION_SEED, run_env_spec
from safeacc.training.progress import list_checkpoints


def pid_episodes(run: Path, episodes: int = 3, gains: PIDGains | None = None,
                 filter_set: dict[str, float] | None = None
                 ) -> Iterator[tuple[str, int, dict[str, Any], dict[str, np.ndarray]]]:
    """(scenario, seed, summary, trace) of the PID (with `gains`) on each validation episode
    of the run (or checkpoint) `run`, with the same random draws as `safeacc select`'s rows;
    `filter_set` replaces settings of the run's filter (e.g. {"k1": 0.5})."""
    path = list_checkpoints(run)[-1] if run.is_dir() else run
    spec, scenarios = run_env_spec(load_checkpoint(path))
    kwargs = {**spec.env_kwargs(), "shift": "agent"}
    if filter_set:
        kwargs["filter"] = {**kwargs["filter"], **filter_set}
    for sc in scenarios:
        vec = TruckACCVecEnv(episodes, spec.scenario(sc), **kwargs)
        vec.reset(seed=VALIDATION_SEED)
        for i in range(episodes):
            env = TruckACCEnv(spec.scenario(sc), **kwargs)
            env.reset(seed=VALIDATION_SEED + i)
            for key in ("v", "mass", "lead_offset"):  # the same draws as select's row i
                assert np.allclose(getattr(env.core, key)[0], getattr(vec.core, key)[i]), key
            s, tr = run_episode(env, PIDController(env, gains), seed=VALIDATION_SEED + i)
            yield sc, VALIDATION_SEED + i, s, tr


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=3)
    a = p.parse_args()
    mpg, ret, gap = [], [], []
    for sc, seed, s, _ in pid_episodes(a.run, a.episodes):
        mpg.append(s["mpg"])
        ret.append(s["episode_return"])
        if np.isfinite(s["mean_inrange_gap_m"]):
            gap.append(s["mean_inrange_gap_m"])
        print(f"{sc} seed {seed}: MPG {s['mpg']:.2f}, return "
              f"{s['episode_return']:.1f}, gap {s['mean_inrange_gap_m']:.1f} m, "
              f"violations {s['violations']}")
    path = list_checkpoints(a.run)[-1] if a.run.is_dir() else a.run
    print(f"PID validation ({path.parent.name} env block): MPG {np.mean(mpg):.2f}, "
          f"return {np.mean(ret):.1f}, in-range gap {np.mean(gap) if gap else np.nan:.1f} m")


if __name__ == "__main__":
    main()
