"""`safeacc train`: hybrid MPO with the ECBF filter, reward shaping or neither."""

from __future__ import annotations

import argparse
import json
import sys

from safeacc.cli.types import add_truck_argument, finite_float, non_negative_int, positive_int
from safeacc.envs.actions import ACTION_MAPS
from safeacc.envs.core import SHIFT_MODES
from safeacc.io import check_output_dir
from safeacc.training.config import PROFILES, SAFETY_MODES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` sub-command."""
    p = subparsers.add_parser("train", help="train the hybrid MPO agent (ECBF filter, reward "
                              "shaping or neither)")
    p.add_argument("--agent", choices=("hmpo",), default="hmpo")
    p.add_argument("--safety", choices=SAFETY_MODES, default=None,
                   help="ecbf: filter + paper reward (default); reward-shaping: no filter, "
                   "-1 below z0 and -10 on collision; none: no filter, paper reward")
    p.add_argument("--reward", default=None, metavar="NAME",
                   help="reward variant (paper, shaping, eco; default paper, shaping for "
                   "--safety reward-shaping)")
    p.add_argument("--reward-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a reward weight (repeatable), e.g. --reward-set w_z=0.1")
    p.add_argument("--filter-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a filter setting (repeatable), e.g. --filter-set k1=0.3")
    p.add_argument("--gear-dwell", type=finite_float, default=None, metavar="S",
                   help="refuse the agent's downshifts for S seconds after an upshift "
                   "(default 0: none, as in the paper; docs/physics.md)")
    p.add_argument("--shift", choices=SHIFT_MODES, default=None,
                   help="who picks the gear: the agent (default, as in the paper) or an "
                   "economy gearbox for the agent's torque (docs/physics.md)")
    p.add_argument("--action-map", choices=ACTION_MAPS, default=None,
                   help="the torque action's map: truck (default; 0 holds the speed), headway "
                   "(0 follows the PID's headway law), fixed (docs/agent.md)")
    p.add_argument("--obs-extras", metavar="A,B", default=None,
                   help="append optional observation features: prev_engine_torque, lead_accel "
                   "(default none, as in the paper; docs/agent.md)")
    add_truck_argument(p, None, "the truck trained on (default clemson_amt; a file is "
                       "recorded by its absolute path and sha256)")
    p.add_argument("--scenario", metavar="A,B", default=None,
                   help="training scenario(s), alternated per episode (default: the profile's)")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="quick: minutes, for smoke checks (default); paper: the paper's setting")
    p.add_argument("--steps", type=positive_int, default=None, help="total env steps")
    p.add_argument("--seed", type=non_negative_int, default=None)
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N",
                   help="env steps between checkpoints")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an agent or loop setting (repeatable), e.g. "
                   "--set batch_size=32")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in DIR from its newest checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar / episode lines")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from safeacc.training.runs import plan_run
    from safeacc.training.trainer import Trainer

    check_output_dir(args.out, "--out")
    for name in (args.scenario or "").split(","):
        if name.endswith("-eval"):  # allowed (a user's choice), but Tables 2-3 evaluate there
            print(f"safeacc train: warning: {name} is an evaluation scenario; a policy trained "
                  "on it is not evaluated on held-out episodes there", file=sys.stderr)
    plan = plan_run(args.out, resume=args.resume, safety=args.safety, profile=args.profile,
                    seed=args.seed,
                    scenarios=args.scenario.split(",") if args.scenario is not None else None,
                    steps=args.steps, checkpoint_every=args.checkpoint_every, sets=args.set,
                    reward=args.reward, reward_sets=args.reward_set, filter_sets=args.filter_set,
                    gear_dwell_s=args.gear_dwell, shift=args.shift,
                    action_map=args.action_map, truck=args.truck,
                    obs_extras=args.obs_extras.split(",") if args.obs_extras is not None
                    else None)
    trainer = Trainer(plan.out, plan.settings, plan.agent, plan.loop, plan.env,
                      resume=plan.resume, show_progress=not args.no_progress)
    result = trainer.run()
    print(json.dumps(result, indent=None, default=float))
    return 0
