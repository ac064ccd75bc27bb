"""Pick the checkpoint of a training run to ship, on validation episodes of the run's own
training scenarios, never on the evaluation scenarios (that would tune on the test set).

Every candidate drives the run's training envs (its env block: reward, filter, scenarios with
random initial gap, lead-speed noise, mass drawn and varied as in training) for fixed
validation seeds that training does not use, deterministically (mean torque, likeliest gear).
The pick: the fewest validation collisions, then the highest mean validation MPG (or return).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.envs.observation import observation_space
from safeacc.envs.vector import TruckACCVecEnv
from safeacc.errors import CheckpointError, ConfigError
from safeacc.evaluate import override_env_kwargs
from safeacc.rollout import run_batch
from safeacc.training.envspec import EnvSpec
from safeacc.training.progress import list_checkpoints, list_policies

VALIDATION_SEED = 10_000  # rows use seeds 10000, 10001, ...; training uses SeedSequence seeds
CRITERIA = ("mpg", "return")


@dataclass(frozen=True)
class Validation:
    """A checkpoint's validation: mean MPG and return, total violations and collisions, and
    the mean in-range gap (over the episodes that had the lead in range; NaN if none did)."""

    checkpoint: Path
    mpg: float
    episode_return: float
    violations: int
    collisions: int
    mean_inrange_gap_m: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        gap = self.mean_inrange_gap_m
        return {"checkpoint": self.checkpoint.name, "mpg": self.mpg,
                "episode_return": self.episode_return, "violations": self.violations,
                "collisions": self.collisions,
                "mean_inrange_gap_m": gap if np.isfinite(gap) else None}


def run_env_spec(data: dict[str, Any]) -> tuple[EnvSpec, tuple[str, ...]]:
    """The env spec and training scenarios a checkpoint was trained with (older checkpoints
    without an env block: rebuilt from their safety mode, the only setting they had)."""
    run = data["run"]
    scenarios = tuple(run["scenarios"])
    if "env" in data:
        return EnvSpec.from_block(data["env"]), scenarios
    return EnvSpec.for_run(str(run["safety"]), scenarios), scenarios


def validate(path: Path, episodes: int = 3, seed: int = VALIDATION_SEED,
             overrides: Mapping[str, Any] | None = None) -> Validation:
    """`episodes` validation episodes per training scenario of the checkpoint's run
    (`overrides` replace env settings or scenario fields, e.g. a short `cycle` for smoke
    tests or `shift` for a probe)."""
    from safeacc.evaluate import checkpoint_truck

    data = load_checkpoint(path)
    env = data.get("env")
    if isinstance(env, Mapping) and "truck" in env:  # a truck file gone or changed: refused
        checkpoint_truck(path, env["truck"])
    try:
        spec, scenarios = run_env_spec(data)
    except (KeyError, TypeError, ConfigError) as exc:  # a hand-made or truncated record
        raise CheckpointError(f"{path}: no readable run settings ({exc})") from None
    policy = load_controller(path, observation_space(spec.obs_extras).shape[0])
    return validate_policy(policy.act_batch, spec, scenarios, episodes, seed, overrides, path)


def validate_policy(act: Callable[[np.ndarray, dict[str, Any]], np.ndarray], spec: EnvSpec,
                    scenarios: Sequence[str], episodes: int = 3, seed: int = VALIDATION_SEED,
                    overrides: Mapping[str, Any] | None = None,
                    label: Path = Path("policy")) -> Validation:
    """`validate` for any batched policy `act(obs, info)` on `spec`'s envs (e.g. a probe's
    wrapped or averaged policy), reported under `label`."""
    mpg, ret, gap, viol, coll = [], [], [], 0, 0
    for sc in scenarios:
        vec = TruckACCVecEnv(episodes, spec.scenario(sc),
                             **override_env_kwargs(spec.env_kwargs(), overrides))
        summaries, _ = run_batch(vec, act, seed=seed)
        mpg += [s["mpg"] for s in summaries]
        ret += [s["episode_return"] for s in summaries]
        gap += [s["mean_inrange_gap_m"] for s in summaries if np.isfinite(s["mean_inrange_gap_m"])]
        viol += sum(int(s["violations"]) for s in summaries)
        coll += sum(int(s["collisions"]) for s in summaries)
    return Validation(label, float(np.mean(mpg)), float(np.mean(ret)), viol, coll,
                      float(np.mean(gap)) if gap else float("nan"))


def select(candidates: Sequence[Path], episodes: int = 3, by: str = "mpg",
           on_result: Callable[[Validation], None] | None = None,
           overrides: Mapping[str, Any] | None = None,
           on_skip: Callable[[Path, str], None] | None = None
           ) -> tuple[Validation, list[Validation]]:
    """Validate every candidate; (the pick, all results): fewest collisions, then best `by`
    (ties: the oldest). An unreadable candidate is skipped (`on_skip(path, why)`, else a
    warning); a CheckpointError only if none is readable."""
    if by not in CRITERIA:
        raise ConfigError(f"selection criterion must be one of {', '.join(CRITERIA)}, got '{by}'")
    if not candidates:
        raise ConfigError("no checkpoints to select from")
    results, errors = [], []
    for path in candidates:
        try:
            r = validate(path, episodes, overrides=overrides)
        except CheckpointError as exc:
            errors.append(str(exc))
            if on_skip is not None:
                on_skip(path, str(exc))
            else:
                warnings.warn(f"skipping {path}: {exc}", stacklevel=2)
            continue
        results.append(r)
        if on_result is not None:
            on_result(r)
    if not results:
        raise CheckpointError("no candidate could be read: " + "; ".join(errors))
    score = (lambda r: r.mpg) if by == "mpg" else (lambda r: r.episode_return)
    best = min(results, key=lambda r: (r.collisions, -score(r)))
    return best, results


def run_candidates(run: Path, last: int) -> list[Path]:
    """The newest `last` checkpoints of a run directory: its policy snapshots (one per
    checkpoint, all kept), or for a run from before them its kept full checkpoints."""
    if not run.is_dir():
        raise ConfigError(f"{run} is a file, not a run directory" if run.exists()
                          else f"run directory {run} does not exist")
    found = list_policies(run) or list_checkpoints(run)
    if not found:
        raise ConfigError(f"no checkpoints in {run}")
    return found[-last:]
