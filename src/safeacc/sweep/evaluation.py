"""After a trial has trained: validate its final checkpoint, pick the best one by the project's
validation rule (`safeacc.selection`: fewest collisions, then highest MPG, on validation
episodes of the training scenarios) and evaluate both on the evaluation scenarios."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safeacc.constants import EVAL_MASS_KG
from safeacc.errors import ConfigError

EVAL_SCENARIOS = ("highway-eval", "urban-eval")
EVAL_KEYS = ("mpg", "mean_inrange_gap_m", "violations", "collisions", "min_gap_m",
             "episode_return")


def eval_checkpoint(path: Path, mass_kg: float | None,
                    overrides: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """The policy of `path` on each evaluation scenario at `mass_kg` (9 t if None), with the
    filter and action map it was trained with; deterministic (mean torque, likeliest gear)."""
    from safeacc.agents.checkpoint import load_checkpoint
    from safeacc.agents.policy import load_controller
    from safeacc.envs.vector import TruckACCVecEnv
    from safeacc.evaluate import policy_env_kwargs
    from safeacc.rollout import run_batch

    env = load_checkpoint(path).get("env") or {}
    policy = load_controller(path)
    out = {}
    for scenario in EVAL_SCENARIOS:
        vec = TruckACCVecEnv(1, scenario, filter=env.get("filter"),
                             **policy_env_kwargs(path, overrides))
        mass = EVAL_MASS_KG if mass_kg is None else mass_kg
        (summary,), _ = run_batch(vec, policy.act_batch, seed=0, options={"mass_kg": [mass]})
        out[scenario] = {k: summary[k] for k in EVAL_KEYS}
    return out


def evaluate_trial(run: Path, mass_kg: float | None, episodes: int = 3, last: int = 8,
                   overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """{"final": ..., "selected": ...}: each checkpoint's name, validation and evaluation,
    the selection among the newest `last` checkpoints (safeacc.selection.select)."""
    from safeacc.selection import run_candidates, select

    candidates = run_candidates(run, last)
    best, results = select(candidates, episodes, overrides=overrides)
    final = next(r for r in results if r.checkpoint == candidates[-1])
    if final is None:  # pragma: no cover - select validates every candidate
        raise ConfigError(f"{run}: the final checkpoint was not validated")
    final_eval = eval_checkpoint(final.checkpoint, mass_kg, overrides)
    best_eval = (final_eval if best.checkpoint == final.checkpoint
                 else eval_checkpoint(best.checkpoint, mass_kg, overrides))
    return {"final": {**final.to_dict(), "eval": final_eval},
            "selected": {**best.to_dict(), "eval": best_eval},
            "candidates": [r.to_dict() for r in results], "episodes": episodes,
            "eval_mass_kg": EVAL_MASS_KG if mass_kg is None else mass_kg,
            "overrides": {k: str(v) for k, v in (overrides or {}).items()}}
