"""How far a residual ("headway" map) policy strays from its law (issue 16): its torque action
on the run's validation episodes, where a = 0 would be the PID's headway law.

    python experiments/learning/residual_actions.py POLICY... [--episodes 3]

Per policy and training scenario: the mean torque action, its mean magnitude and the share of
agent steps with |a| > 0.05, with the lead in range and out of it; then the validation return
and MPG against a = 0 on the same episodes (`headway_zero.py`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.envs.core import OBS_KEYS, OBSERVATION_SPACE
from safeacc.selection import run_env_spec, validate_policy

SMALL = 0.05  # |a| above this counts as a correction
IN_RANGE = OBS_KEYS.index("in_range")


def action_stats(path: Path, episodes: int = 3,
                 overrides: dict[str, Any] | None = None) -> dict[str, dict[str, float]]:
    """{scenario: {"in_mean", "in_abs", "in_share", "out_...", "return", "mpg"}} of the policy
    at `path` on its run's validation episodes (`validate_policy`), the phase being the
    in-range flag of the observation the action answers (NaN where a phase has no steps)."""
    spec, scenarios = run_env_spec(load_checkpoint(path))
    policy = load_controller(path, OBSERVATION_SPACE.shape[0])
    out = {}
    for sc in scenarios:
        actions: list[np.ndarray] = []
        flags: list[np.ndarray] = []

        def act(obs: np.ndarray, info: dict[str, Any], actions: list[np.ndarray] = actions,
                flags: list[np.ndarray] = flags) -> np.ndarray:
            a = policy.act_batch(obs, info)
            actions.append(np.asarray(a)[:, 0].copy())
            flags.append(obs[:, IN_RANGE] > 0.5)
            return a

        v = validate_policy(act, spec, [sc], episodes, overrides=overrides, label=path)
        a_all, in_range = np.concatenate(actions), np.concatenate(flags)
        row: dict[str, float] = {"return": v.episode_return, "mpg": v.mpg}
        for phase, want in (("in", True), ("out", False)):
            a = a_all[in_range == want]
            row[f"{phase}_mean"] = float(a.mean()) if a.size else float("nan")
            row[f"{phase}_abs"] = float(np.abs(a).mean()) if a.size else float("nan")
            row[f"{phase}_share"] = float((np.abs(a) > SMALL).mean()) if a.size else float("nan")
        out[sc] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", type=Path, nargs="+")
    ap.add_argument("--episodes", type=int, default=3)
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    for path in a.policies:
        for sc, r in action_stats(path, a.episodes).items():
            print(f"{path.parent.parent.name}/{path.name} {sc}: in range a mean "
                  f"{r['in_mean']:+.3f} |a| {r['in_abs']:.3f} share>{SMALL} "
                  f"{r['in_share']:.2f}; out of range a mean {r['out_mean']:+.3f} |a| "
                  f"{r['out_abs']:.3f} share {r['out_share']:.2f}; return {r['return']:.1f} "
                  f"mpg {r['mpg']:.3f}", flush=True)


if __name__ == "__main__":
    main()
