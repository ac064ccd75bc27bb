"""`safeacc train` with moving starts (an experiment, not the paper's setting): training
episodes begin at a random host speed in [0, v_set] in a random valid gear.

Made to test whether the gear head's collapse is a local optimum of exploration (docs/agent.md,
session 5): a policy that only ever cruises in one gear never learns to hold v_set in the
others, so the critic never sees an upshift pay. Moving starts put the truck in every gear at
cruise from the first episode. The initial speed is capped so the gap to a standing lead closes
in no less than 25 s (`safeacc.envs.acc.INITIAL_CLOSING_TIME_S`). Evaluation is unchanged
(standstill, 1500 m). Run:

    python scripts/train_random_start.py -- --safety ecbf --profile paper --out RUN ...

Everything after `--` goes to `safeacc train` (also for `--resume`).
"""

from __future__ import annotations

import sys
from dataclasses import replace

from safeacc.cli import main as safeacc_main
from safeacc.envs import acc

TRAINING_SCENARIOS = ("urban-train", "highway-train")


def use_moving_starts() -> None:
    """Give the training scenarios initial speeds drawn in [0, v_set]."""
    for name in TRAINING_SCENARIOS:
        sc = acc.SCENARIOS[name]
        acc.SCENARIOS[name] = replace(sc, initial_speed_mps=(0.0, sc.v_set_mps))


def main() -> int:
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else -1
    use_moving_starts()
    return safeacc_main(["train", *argv[split + 1:]])


if __name__ == "__main__":
    sys.exit(main())
