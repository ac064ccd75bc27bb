"""Pick the checkpoint of a training run to ship, on validation episodes, never on the
evaluation scenarios (that would tune on the test set).

Every kept checkpoint of RUN drives the run's own training scenarios (random initial gap,
lead-speed noise, mass drawn and varied as in training) for fixed validation seeds that
training does not use, deterministically (mean torque, likeliest gear), under the run's
safety mode. The pick: the fewest validation collisions, then the highest mean validation
MPG. Run:

    python scripts/select_checkpoint.py RUN_DIR [--episodes 3] [--last 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safeacc.agents.hmpo import load_checkpoint, load_controller
from safeacc.envs.vector import TruckACCVecEnv
from safeacc.evaluate import run_batch
from safeacc.train import list_checkpoints

VALIDATION_SEED = 10_000  # rows use seeds 10000, 10001, ...; training uses SeedSequence seeds


def validate(path: Path, scenarios: list[str], safety: str, episodes: int) -> dict[str, Any]:
    """Mean MPG / return and total violations and collisions over the validation episodes."""
    policy = load_controller(path)
    mpg, ret, viol, coll = [], [], 0, 0
    for sc in scenarios:
        vec: Any = TruckACCVecEnv(episodes, sc,
                                  reward="shaping" if safety == "reward-shaping" else "paper")
        if safety == "ecbf":
            from safeacc.safety import SafetyFilterVec

            vec = SafetyFilterVec(vec)
        summaries, _ = run_batch(vec, policy.act_batch, seed=VALIDATION_SEED)
        mpg += [s["mpg"] for s in summaries]
        ret += [s["episode_return"] for s in summaries]
        viol += sum(int(s["violations"]) for s in summaries)
        coll += sum(int(s["collisions"]) for s in summaries)
    return {"mpg": float(np.mean(mpg)), "return": float(np.mean(ret)), "violations": viol,
            "collisions": coll}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=3, help="validation episodes per scenario")
    p.add_argument("--last", type=int, default=8, help="consider the newest N checkpoints")
    args = p.parse_args()
    torch.set_num_threads(1)
    ckpts = list_checkpoints(args.run)[-args.last:]
    if not ckpts:
        raise SystemExit(f"select_checkpoint: no checkpoints in {args.run}")
    run = load_checkpoint(ckpts[-1])["run"]
    print(f"validation: {run['scenarios']} x {args.episodes} episodes (seeds "
          f"{VALIDATION_SEED}..), safety {run['safety']}")
    print(f"{'checkpoint':26s} {'MPG':>6s} {'return':>8s} {'violations':>10s} {'collisions':>10s}")
    best = None
    for path in ckpts:
        r = validate(path, list(run["scenarios"]), run["safety"], args.episodes)
        print(f"{path.name:26s} {r['mpg']:6.2f} {r['return']:8.1f} {r['violations']:10d} "
              f"{r['collisions']:10d}", flush=True)
        if best is None or (r["collisions"], -r["mpg"]) < (best[1]["collisions"],
                                                            -best[1]["mpg"]):
            best = (path, r)
    print(f"pick: {best[0].name}")


if __name__ == "__main__":
    main()
