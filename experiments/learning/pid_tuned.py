"""How far does a causal controller get on the eco reward without learning? (issue 16)

Tunes the PID baseline's gains on the validation episodes `safeacc select` scores an eco run
with (training scenarios, the run's env block: eco reward, ECBF), picks the gains with the
highest mean validation eco return (the learners' own criterion) and, separately, the highest
validation MPG among gains whose validation gap is within 1.1x the default PID's; then runs
the default and both picks once on the eval scenarios at 9 t behind the same filter. Run:

    python experiments/learning/pid_tuned.py src/safeacc/data/checkpoints/rl-ecbf-eco_seed0.pt
        [--workers 1] [--episodes 3] [--search line|grid] [--k1 0.5]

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
        "kp_gap": (0.02, 0.04), "accel_max": (0.5, 1.0)}  # session 29 (the default a corner)
# session 30: each gain on both sides of the default (t_h up past the gap rule's cap), one at a
# time, then each pick rule's per-gain best values combined
LINE = {"t_headway_s": (3.1, 3.4, 4.0, 4.3, 4.6, 4.9), "kp_speed": (0.2, 0.6, 0.8),
        "kd_gap": (0.3, 0.9, 1.2), "kp_gap": (0.02, 0.06, 0.08), "accel_max": (0.5, 1.5)}


def validation(args: tuple[Path, dict[str, float], int, dict[str, float]]
               ) -> tuple[float, float, float]:
    """Mean (eco return, MPG, in-range gap) of the PID with `gains` on the validation rows."""
    from pid_validation import pid_episodes  # the experiments' sibling module

    run, gains, episodes, filter_set = args
    rows = [s for _, _, s, _ in pid_episodes(run, episodes, replace(PIDGains(), **gains),
                                             filter_set)]
    gaps = [s["mean_inrange_gap_m"] for s in rows if np.isfinite(s["mean_inrange_gap_m"])]
    return (float(np.mean([s["episode_return"] for s in rows])),
            float(np.mean([s["mpg"] for s in rows])), float(np.mean(gaps)))


def eval_row(args: tuple[Path, dict[str, float], str, dict[str, float]]) -> dict[str, float]:
    """One eval episode at 9 t behind the run's filter (with `filter_set`), eco reward."""
    run, gains, scenario, filter_set = args
    spec, _ = run_env_spec(load_checkpoint(run))
    kwargs = {**spec.env_kwargs(), "shift": "agent"}
    kwargs["filter"] = {**kwargs["filter"], **filter_set}
    env = TruckACCEnv(scenario, mass_kg=9000.0, **kwargs)
    s, _ = run_episode(env, PIDController(env, replace(PIDGains(), **gains)), seed=0)
    return {k: float(s[k]) for k in ("mpg", "episode_return", "mean_inrange_gap_m",
                                      "violations")}


def picks_of(combos: list[dict[str, float]], vals: list[tuple[float, float, float]],
             default: dict[str, float]) -> dict[str, dict[str, float]]:
    """The two picks, on validation only: the highest eco return, and the highest MPG among
    gains whose validation gap is within 1.1x the default's."""
    z_def = vals[combos.index(default)][2]
    ok = [i for i, v in enumerate(vals) if v[2] <= 1.1 * z_def]
    return {"pick-return": combos[int(np.argmax([v[0] for v in vals]))],
            "pick-mpg-in-gap": combos[max(ok, key=lambda i: vals[i][1])]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="an eco checkpoint (its env block and scenarios)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--search", choices=("grid", "line"), default="line",
                   help="grid: session 29's 32 sets (the default at a corner); line: each gain "
                   "both ways from the default, then the picks' per-gain bests combined")
    p.add_argument("--k1", type=float, default=None,
                   help="replace the run's ECBF k1 (validation and eval alike), e.g. 0.5")
    a = p.parse_args()
    fset = {} if a.k1 is None else {"k1": a.k1}
    default = {k: getattr(PIDGains(), k) for k in GRID}
    if a.search == "grid":
        combos = [dict(zip(GRID, v, strict=True)) for v in itertools.product(*GRID.values())]
    else:
        combos = [{**default, k: x} for k, xs in LINE.items() for x in xs]
    if default not in combos:
        combos.insert(0, default)
    with ProcessPoolExecutor(a.workers) as pool:
        def score(cs: list[dict[str, float]]) -> list[tuple[float, float, float]]:
            out = list(pool.map(validation, [(a.run, c, a.episodes, fset) for c in cs]))
            for c, (r, m, z) in zip(cs, out, strict=True):
                print(f"validation {c}: return {r:.1f}, MPG {m:.3f}, gap {z:.1f} m", flush=True)
            return out

        vals = score(combos)
        if a.search == "line":  # each rule's best value per gain (on its own axis), combined
            z_cap = 1.1 * vals[combos.index(default)][2]
            extra = []
            for crit in (0, 1):
                best = dict(default)
                for k in LINE:
                    axis = [i for i, c in enumerate(combos)
                            if all(c[j] == default[j] for j in GRID if j != k)
                            and (crit == 0 or vals[i][2] <= z_cap)]
                    best[k] = combos[max(axis, key=lambda i: vals[i][crit])][k]
                if best not in combos and best not in extra:
                    extra.append(best)
            combos += extra
            vals += score(extra)
        picks = {"default": default, **picks_of(combos, vals, default)}
        for name, c in picks.items():
            print(f"{name}: {c} validation {vals[combos.index(c)]}", flush=True)
        jobs = [(name, (a.run, c, sc, fset)) for name, c in picks.items()
                for sc in ("highway-eval", "urban-eval")]
        rows = list(pool.map(eval_row, [j for _, j in jobs]))
    for (name, (_, _, sc, _)), row in zip(jobs, rows, strict=True):
        print(f"eval {name} {sc}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print({n: asdict(replace(PIDGains(), **c)) for n, c in picks.items()})


if __name__ == "__main__":
    main()
