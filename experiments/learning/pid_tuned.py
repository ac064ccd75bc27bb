"""How far does a causal controller get on the eco reward without learning? (issue 16)

Tunes the PID baseline's gains on the validation episodes `safeacc select` scores an eco run
with (training scenarios, the run's env block: eco reward, ECBF), picks the gains with the
highest mean validation eco return (the learners' own criterion) and, separately, the highest
validation MPG among gains whose validation gap is within 1.1x the default PID's; then runs
the default and both picks once on the eval scenarios at 9 t behind the same filter. Run:

    python experiments/learning/pid_tuned.py src/safeacc/data/checkpoints/rl-ecbf-eco_seed0.pt
        [--workers 1] [--episodes 3]

The eval rows are read after the picks are made, never to make them.
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.envs.acc import TruckACCEnv
from safeacc.rollout import run_episode
from safeacc.selection import run_env_spec

GRID = {"t_headway_s": (3.7, 4.0), "kp_speed": (0.2, 0.4), "kd_gap": (0.3, 0.6),
        "kp_gap": (0.02, 0.04), "accel_max": (0.5, 1.0)}


def validation(args: tuple[Path, dict[str, float], int]) -> tuple[float, float, float]:
    """Mean (eco return, MPG, in-range gap) of the PID with `gains` on the validation rows."""
    from pid_validation import pid_episodes  # the experiments' sibling module

    run, gains, episodes = args
    rows = [s for _, _, s, _ in pid_episodes(run, episodes, replace(PIDGains(), **gains))]
    gaps = [s["mean_inrange_gap_m"] for s in rows if np.isfinite(s["mean_inrange_gap_m"])]
    return (float(np.mean([s["episode_return"] for s in rows])),
            float(np.mean([s["mpg"] for s in rows])), float(np.mean(gaps)))


def eval_row(args: tuple[Path, dict[str, float], str]) -> dict[str, float]:
    """One eval episode at 9 t behind the run's filter, eco reward."""
    run, gains, scenario = args
    spec, _ = run_env_spec(load_checkpoint(run))
    env = TruckACCEnv(scenario, mass_kg=9000.0, **{**spec.env_kwargs(), "shift": "agent"})
    s, _ = run_episode(env, PIDController(env, replace(PIDGains(), **gains)), seed=0)
    return {k: float(s[k]) for k in ("mpg", "episode_return", "mean_inrange_gap_m",
                                      "violations")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="an eco checkpoint (its env block and scenarios)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--episodes", type=int, default=3)
    a = p.parse_args()
    combos = [dict(zip(GRID, v, strict=True)) for v in itertools.product(*GRID.values())]
    default = {k: getattr(PIDGains(), k) for k in GRID}
    if default not in combos:
        combos.insert(0, default)
    with ProcessPoolExecutor(a.workers) as pool:
        vals = list(pool.map(validation, [(a.run, c, a.episodes) for c in combos]))
        for c, (r, m, z) in zip(combos, vals, strict=True):
            print(f"validation {c}: return {r:.1f}, MPG {m:.3f}, gap {z:.1f} m", flush=True)
        z_def = vals[combos.index(default)][2]
        by_return = combos[int(np.argmax([v[0] for v in vals]))]
        ok = [i for i, v in enumerate(vals) if v[2] <= 1.1 * z_def]
        by_mpg = combos[max(ok, key=lambda i: vals[i][1])]
        picks = {"default": default, "pick-return": by_return, "pick-mpg-in-gap": by_mpg}
        for name, c in picks.items():
            print(f"{name}: {c} validation {vals[combos.index(c)]}", flush=True)
        jobs = [(a.run, c, sc) for c in picks.values() for sc in ("highway-eval", "urban-eval")]
        rows = list(pool.map(eval_row, jobs))
    for (_, c, sc), row in zip(jobs, rows, strict=True):
        name = next(n for n, g in picks.items() if g == c)
        print(f"eval {name} {sc}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print({n: asdict(replace(PIDGains(), **c)) for n, c in picks.items()})


if __name__ == "__main__":
    main()
