"""Where eco's speed term out of range loses return: per controller, on one episode, the
out-of-range steps split into the episode's start (before the truck first reaches v_set -
0.5 m/s) and the rest, with each part's steps, mean speed error and shortfall (w_v x steps -
the term's sum), and the rest's time below v_set by how far (issue 16: the eco picks lose most
of their return to the PID there, `return_terms.py --seed 10000`).

    python experiments/learning/speed_shortfall.py pid CHECKPOINT... [--scenario highway-train]
        [--seed 10000]

The PID unfiltered, policies behind the ECBF with their own env settings (return_terms.py's
`table2_setup`).
Measures; never selects.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from safeacc.envs.reward import ECO_WEIGHTS
from safeacc.rollout import run_episode

try:  # run as a script: experiments/learning is on sys.path
    from return_terms import table2_setup
except ModuleNotFoundError:  # imported as learning.speed_shortfall (experiments/ on sys.path)
    from learning.return_terms import table2_setup


def split(trace: dict[str, np.ndarray], w_v: float = ECO_WEIGHTS["w_v"]) -> dict[str, float]:
    """Out-of-range steps, mean |v - v_set| and eco's w_v shortfall, at the start and after."""
    v, vs = trace["v_host"], trace["v_set"]
    out = trace["in_range"] < 0.5
    reached = np.flatnonzero(v >= vs - 0.5)
    start = np.arange(v.size) < (reached[0] if reached.size else v.size)
    err = np.abs(v - vs)
    short = w_v * (1.0 - 0.1 ** (err / vs))
    row: dict[str, float] = {}
    for name, m in (("start", out & start), ("rest", out & ~start)):
        row[f"{name}_steps"] = float(m.sum())
        row[f"{name}_err"] = float(err[m].mean()) if m.any() else 0.0
        row[f"{name}_short"] = float(short[m].sum())
    rest = out & ~start
    row["rest_bias"] = float((v - vs)[rest].mean()) if rest.any() else 0.0
    for lo, hi in ((0.5, 2.0), (2.0, 1e9)):
        m = rest & (vs - v > lo) & (vs - v <= hi)
        row[f"below_{lo:g}"] = float(m.sum())
        row[f"below_{lo:g}_short"] = float(short[m].sum())
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", help='"pid" or policy checkpoints')
    p.add_argument("--scenario", default="highway-train")
    p.add_argument("--seed", type=int, default=10000)
    a = p.parse_args()
    torch.set_num_threads(1)
    print(f"{a.scenario}, seed {a.seed}: out-of-range steps, mean |v - v_set| m/s, eco w_v "
          "shortfall (after the start also the mean v - v_set); after the start, steps "
          "(shortfall) 0.5-2 and > 2 m/s below v_set")
    for c in a.controllers:
        _, tr = run_episode(*table2_setup(c, a.scenario, "eco"), seed=a.seed)
        r = split(tr)
        print(f"{Path(c).name[:24]:24s} start {r['start_steps']:5.0f} {r['start_err']:5.2f} "
              f"{r['start_short']:6.1f} | rest {r['rest_steps']:5.0f} {r['rest_err']:5.2f} "
              f"{r['rest_short']:6.1f} {r['rest_bias']:+5.2f} | {r['below_0.5']:5.0f} "
              f"({r['below_0.5_short']:5.1f}) "
              f"{r['below_2']:5.0f} ({r['below_2_short']:5.1f})", flush=True)


if __name__ == "__main__":
    main()
