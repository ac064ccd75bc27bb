"""How eco's gap term (its decay beyond the headway band, `z_excess_m`) ranks following
distance against fuel: the PID baseline at several time headways on a run's validation
episodes (training scenarios, seeds 10000+), scored by eco with several `z_excess_m`.

    python experiments/eco_gap_calibration.py RUN_OR_CHECKPOINT [--headways 3.7,5,6.5,8]
        [--z-excess 350,150,75] [--episodes 3]

The shipped eco policies follow 1.4-2x further back than the PID (issue 16). If eco's return
rises with the PID's headway for a `z_excess_m`, that reward pays for following far back; the
value at which the return peaks near the PID's own headway (3.7 s) prices gap against fuel as
the acceptance does (gap <= 1.1x the PID's). Validation episodes only, never the eval ones.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
from learning.pid_validation import pid_episodes  # experiments/learning/

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.controllers.pid import PIDGains
from safeacc.selection import run_env_spec
from safeacc.training.progress import list_checkpoints


def rescored_return(episode_return: float, trace: dict[str, np.ndarray],
                    weights: dict[str, float], z0_m: float, z_excess_m: float) -> float:
    """The episode's eco return had its gap term decayed over `z_excess_m` instead of the
    run's: only eco's in-range gap term depends on it, so it is swapped step by step."""
    band = z0_m + weights["band_margin_m"] + weights["t_h"] * trace["v_host"]
    ex = np.maximum(trace["gap"] - band, 0.0)
    d = weights["w_z"] * (0.1 ** (ex / z_excess_m) - 0.1 ** (ex / weights["z_excess_m"]))
    return episode_return + float(d[trace["in_range"] > 0.5].sum())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--headways", default="3.7,5,6.5,8")
    p.add_argument("--z-excess", default="350,150,75")
    p.add_argument("--episodes", type=int, default=3)
    a = p.parse_args()
    path = list_checkpoints(a.run)[-1] if a.run.is_dir() else a.run
    spec, _ = run_env_spec(load_checkpoint(path))
    w = dict(spec.reward_weights)
    zex = [float(x) for x in a.z_excess.split(",")]
    print(f"{'t_h s':>6}{'MPG':>7}{'gap m':>7}"
          + "".join(f"{'R z_ex=' + format(z, 'g'):>12}" for z in zex))
    for t_h in (float(x) for x in a.headways.split(",")):
        mpg, gap, ret = [], [], {z: [] for z in zex}
        gains = replace(PIDGains(), t_headway_s=t_h)
        for _, _, s, tr in pid_episodes(path, a.episodes, gains):
            for z in zex:
                ret[z].append(rescored_return(s["episode_return"], tr, w, spec.z0_m, z))
            mpg.append(s["mpg"])
            if np.isfinite(s["mean_inrange_gap_m"]):
                gap.append(s["mean_inrange_gap_m"])
        print(f"{t_h:>6.1f}{np.mean(mpg):>7.2f}{np.mean(gap):>7.1f}"
              + "".join(f"{np.mean(ret[z]):>12.1f}" for z in zex), flush=True)


if __name__ == "__main__":
    main()
