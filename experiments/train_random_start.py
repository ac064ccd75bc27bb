"""`safeacc train` with moving starts (an experiment, not the paper's setting): training
episodes begin at a random host speed in [0, v_set] in a random valid gear.

Made to test whether the gear head's collapse is a local optimum of exploration
(experiments/LOG.md, session 5): a policy that only ever cruises in one gear never learns to
hold v_set in the others, so the critic never sees an upshift pay. Moving starts put the truck
in every gear at cruise from the first episode. The initial speed is capped so the gap to a
standing lead closes in no less than 25 s (`INITIAL_CLOSING_TIME_S`). Evaluation is unchanged
(standstill, 1500 m). The scenarios are new `Scenario` objects in the run's env spec, recorded
in its config.json, so `safeacc train --resume --out RUN` continues the run as it started. Run:

    python experiments/train_random_start.py --out RUN [--safety ecbf --profile paper ...]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from types import MappingProxyType

from safeacc.training.envspec import EnvSpec
from safeacc.training.runs import plan_run
from safeacc.training.trainer import Trainer


def moving_starts(spec: EnvSpec) -> EnvSpec:
    """The same envs with initial speeds drawn in [0, v_set]."""
    scenarios = {n: replace(s, initial_speed_mps=(0.0, s.v_set_mps))
                 for n, s in spec.scenarios.items()}
    return replace(spec, scenarios=MappingProxyType(scenarios))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--safety", default=None)
    p.add_argument("--profile", default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--set", action="append", default=[])
    args = p.parse_args(argv)
    plan = plan_run(args.out, safety=args.safety, profile=args.profile, seed=args.seed,
                    steps=args.steps, sets=args.set)
    Trainer(plan.out, plan.settings, plan.agent, plan.loop, moving_starts(plan.env)).run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
