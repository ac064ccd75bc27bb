"""Does averaging a run's last snapshots cancel the drift of their cruise bias? (LOG.md session
17: each eco snapshot settles at a cruise speed that moves by up to +-0.4 m/s every 50 k env
steps, and the critic does not resolve it.) The policy whose torque is the mean of the last N
snapshots' torque actions (the gear action the newest one's; the economy gearbox ignores it),
validated as `safeacc select` validates one snapshot, with its cruise equilibrium; against the
snapshots' own validation (RUN/selection.json when it holds them, else validated here).

    python experiments/learning/snapshot_average.py RUN [--last 8]

A probe of the mechanism, not a controller: averaging in action space is not a network.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.envs.core import OBSERVATION_SPACE
from safeacc.selection import run_env_spec, validate, validate_policy
from safeacc.training.progress import list_policies

try:  # run as a script: experiments/learning is on sys.path
    import cruise_offset as co
except ModuleNotFoundError:  # imported as learning.snapshot_average (experiments/ on sys.path)
    from learning import cruise_offset as co

Act = Callable[[np.ndarray, Any], np.ndarray]


def averaged(acts: Sequence[Act]) -> Act:
    """A batched policy: the mean torque action of `acts`, the gear action of the last."""
    def act(obs: np.ndarray, info: Any = None) -> np.ndarray:
        out = [np.asarray(f(obs, info), dtype=np.float32) for f in acts]
        a = out[-1].copy()
        a[:, 0] = np.mean([o[:, 0] for o in out], axis=0)
        return a
    return act


def own_validation(run: Path, paths: Sequence[Path]) -> list[dict[str, Any]]:
    """Each snapshot's validation: from RUN/selection.json if it has them all, else run."""
    sel = run / "selection.json"
    if sel.exists():
        rows = {r["checkpoint"]: r for r in json.loads(sel.read_text())["candidates"]}
        if all(p.name in rows for p in paths):
            return [rows[p.name] for p in paths]
    return [validate(p).to_dict() for p in paths]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--last", type=int, default=8)
    a = p.parse_args()
    torch.set_num_threads(1)
    paths = list_policies(a.run)[-a.last:]
    spec, scenarios = run_env_spec(load_checkpoint(paths[-1]))
    acts = [load_controller(q, OBSERVATION_SPACE.shape[0]).act_batch for q in paths]
    obs, mask = co.cruise_state(spec, "highway-train")
    print(f"{a.run}: validation (return / MPG / in-range gap m) and cruise equilibrium "
          "(v - v_set m/s, highway-train)")
    own = own_validation(a.run, paths)
    for q, f, r in zip(paths, acts, own, strict=True):
        eq = co.equilibrium(co.torque_mean(f, mask), obs)
        print(f"  {q.name}: {r['episode_return']:.1f} / {r['mpg']:.2f} / "
              f"{r['mean_inrange_gap_m'] or float('nan'):.0f}, {eq:+.2f}", flush=True)
    print(f"  mean of the {len(paths)}: {np.mean([r['episode_return'] for r in own]):.1f} / "
          f"{np.mean([r['mpg'] for r in own]):.2f}")
    avg = averaged(acts)
    v = validate_policy(avg, spec, scenarios, label=Path("average"))
    eq = co.equilibrium(co.torque_mean(avg, mask), obs)
    print(f"  averaged torque: {v.episode_return:.1f} / {v.mpg:.2f} / "
          f"{v.mean_inrange_gap_m:.0f}, {eq:+.2f}; violations {v.violations}, collisions "
          f"{v.collisions}")


if __name__ == "__main__":
    main()
