"""Train the multi-seed runs of `safeacc reproduce --profile paper --seeds N --out DIR` in a
chosen controller order (same TrialSpecs, same run dirs, so reproduce reuses them and
`ship_multiseed.py` picks among their policy snapshots, RUN/policies/policy_<step>.pt).

    python experiments/learning/multiseed.py /work/runs/rep16 \
        --order rl-ecbf,rl-ecbf-eco,rl-reward-shaping          # Ray, one trial per core
    python experiments/learning/multiseed.py /work/runs/rep17 --order rl-ecbf-eco \
        --only-seed 0 &    # ... one process per seed: three trials on two cores
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from safeacc.envs.actions import ACTION_MAPS
from safeacc.envs.core import SHIFT_MODES
from safeacc.reproduce import training_trials
from safeacc.sweep.runner import run_trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--order", default="rl-ecbf,rl-ecbf-eco,rl-reward-shaping")
    ap.add_argument("--steps", type=int, default=None,
                    help="env steps per run (default: the profile's)")
    ap.add_argument("--only-seed", type=int, default=None,
                    help="train only this seed, in this process without Ray (start one "
                         "process per seed to run more trials than cores)")
    ap.add_argument("--gear-dwell", type=float, default=None, metavar="S",
                    help="train with EnvSpec.gear_dwell_s = S (default: the recipe's)")
    ap.add_argument("--shift", choices=SHIFT_MODES, default=None,
                    help="train with EnvSpec.shift (default: the recipe's)")
    ap.add_argument("--action-map", choices=ACTION_MAPS, default=None,
                    help="train with EnvSpec.action_map (default: the recipe's)")
    ap.add_argument("--obs-extras", default=None, metavar="A,B",
                    help="train with EnvSpec.obs_extras (e.g. prev_engine_torque,lead_accel; "
                         "default: the recipe's)")
    ap.add_argument("--reward-set", action="append", default=[], metavar="KEY=VALUE",
                    help="replace a weight of the recipe's reward (repeatable), as "
                         "`safeacc train --reward-set`")
    ap.add_argument("--filter-set", action="append", default=[], metavar="KEY=VALUE",
                    help="replace a setting of the recipe's filter (repeatable), as "
                         "`safeacc train --filter-set` (e.g. k1=0.5)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="add a setting to the recipe's `safeacc train --set` (repeatable), "
                         "e.g. twin_critic=true")
    a = ap.parse_args()
    planned = training_trials(a.out, a.profile, a.seeds, a.steps, a.order.split(","))
    dwell = a.gear_dwell
    trials = [(replace(spec, gear_dwell_s=spec.gear_dwell_s if dwell is None else dwell,
                      shift=a.shift or spec.shift,
                      action_map=a.action_map or spec.action_map,
                      obs_extras=(tuple(a.obs_extras.split(",")) if a.obs_extras
                                  else spec.obs_extras),
                      reward_sets=(*spec.reward_sets, *a.reward_set),
                      filter_sets=(*spec.filter_sets, *a.filter_set),
                      sets=(*spec.sets, *a.set)), run)
              for _, spec, run in planned if a.only_seed is None or spec.seed == a.only_seed]
    for rec in run_trials(trials, evaluate=False, show_progress=False,
                          use_ray=a.only_seed is None):
        print(rec.get("dirname", ""), rec.get("error", "ok"), flush=True)


if __name__ == "__main__":
    main()
