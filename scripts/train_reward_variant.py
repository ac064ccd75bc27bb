"""`safeacc train` under a variant of the paper's reward (an experiment, not the paper's
method): the fuel weight w_f and the in-range gap weight w_z of equations (17)/(18) scaled.

Made to test whether the reward is what keeps the RL from the PID's MPG (docs/agent.md,
session 4). Every other term and weight stays as SPEC section 4 fixes it; the evaluation
(`safeacc evaluate`, `scripts/select_checkpoint.py`) still scores the paper's reward. Run:

    python scripts/train_reward_variant.py --w-f 0.175 --w-z 0.1 -- --resume --out RUN ...

Everything after `--` goes to `safeacc train`.
"""

from __future__ import annotations

import argparse
import sys

from safeacc.cli import main as safeacc_main
from safeacc.envs import acc


def variant_weights(w_f: float, w_z: float) -> dict[str, float]:
    """The paper's reward weights with w_f and w_z replaced (the paper's: 0.175 and 0.325)."""
    return {**acc.PAPER_REWARD_WEIGHTS, "w_f": w_f, "w_z": w_z}


def main() -> int:
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--w-f", type=float, default=0.175, help="fuel weight (paper 0.175)")
    p.add_argument("--w-z", type=float, default=0.325, help="in-range gap weight (paper 0.325)")
    args = p.parse_args(argv[:split])
    acc.ACCBatch.reward_weights = variant_weights(args.w_f, args.w_z)
    return safeacc_main(["train", *argv[split + 1:]])


if __name__ == "__main__":
    sys.exit(main())
