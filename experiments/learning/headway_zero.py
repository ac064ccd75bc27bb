"""What the "headway" action map's a = 0 drives like (issue 16): the zero torque action on a
run's validation episodes, under the run's env block with action_map="headway" (and the PID
there for reference), scored as `safeacc select` scores a checkpoint.

    python experiments/learning/headway_zero.py RUN_OR_CHECKPOINT [--episodes 3]

A residual policy starts near a = 0, so this is where its training starts from.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.selection import Validation, run_env_spec, validate_policy
from safeacc.training.progress import list_policies


def zero_action(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
    """a = 0 for torque and gear change in every row."""
    return np.zeros((len(obs), 2), dtype=np.float32)


def headway_zero(run: Path, episodes: int = 3, shift: str | None = None,
                 overrides: dict[str, Any] | None = None) -> Validation:
    """The zero action's validation under `run`'s env block with the "headway" map (`shift`
    replaces the run's gearbox mode when given, `overrides` env settings as in `validate`)."""
    path = (list_policies(run) or [run])[-1] if run.is_dir() else run
    spec, scenarios = run_env_spec(load_checkpoint(path))
    spec = replace(spec, action_map="headway", shift=shift or spec.shift)
    return validate_policy(zero_action, spec, scenarios, episodes, overrides=overrides,
                           label=Path("a=0 headway"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--shift", default=None)
    a = ap.parse_args()
    r = headway_zero(a.run, a.episodes, a.shift)
    print(f"a=0 headway: mpg {r.mpg:.3f} return {r.episode_return:.1f} gap "
          f"{r.mean_inrange_gap_m:.1f} m violations {r.violations} collisions {r.collisions}")


if __name__ == "__main__":
    main()
