"""`safeacc sweep`: train a grid of runs (seeds x safety x reward x mass) on Ray, then validate,
evaluate and summarise them (docs/sweep.md)."""

from __future__ import annotations

import argparse
from typing import Any

from safeacc.cli.types import finite_float, positive_int
from safeacc.envs.core import SHIFT_MODES
from safeacc.errors import ConfigError
from safeacc.io import check_output_dir
from safeacc.training.config import PROFILES

MAX_CPUS_PER_TRIAL = 256


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `sweep` sub-command."""
    p = sub.add_parser("sweep", help="train a grid of runs (seeds x safety x reward x mass) "
                       "on a local Ray or a cluster, then evaluate and summarise them")
    p.add_argument("--grid", metavar="SWEEP.toml",
                   help="the grid as TOML (keys as the options below; options override it)")
    p.add_argument("--seeds", metavar="0,1,2", help="seeds (default 0)")
    p.add_argument("--safety", metavar="A,B", help="safety modes: ecbf, reward-shaping, none")
    p.add_argument("--reward", metavar="A,B", help="reward variants (paper, shaping, eco)")
    p.add_argument("--mass", metavar="KG,KG", help="truck masses in kg: each trial trains at "
                   "one fixed mass and is evaluated at it (default: the scenarios' 5-10 t, "
                   "evaluated at 9 t)")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="training profile of every trial (default quick)")
    p.add_argument("--steps", type=positive_int, default=None, help="env steps per trial")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N")
    p.add_argument("--scenario", metavar="A,B", default=None, help="training scenario(s)")
    p.add_argument("--gear-dwell", type=finite_float, default=None, metavar="S",
                   dest="gear_dwell_s", help="every trial's gear dwell in seconds (safeacc "
                   "train --gear-dwell; default 0)")
    p.add_argument("--shift", choices=SHIFT_MODES, default=None,
                   help="who picks every trial's gear (safeacc train --shift; default agent)")
    p.add_argument("--truck", default=None, metavar="PRESET|FILE.json",
                   help="every trial's truck (safeacc train --truck; default clemson_amt)")
    for opt, what in (("--set", "agent or loop setting"), ("--reward-set", "reward weight"),
                      ("--filter-set", "filter setting")):
        p.add_argument(opt, action="append", default=None, metavar="KEY=VALUE",
                       help=f"override a {what} of every trial (repeatable)")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep directory (trials in "
                   "DIR/trials, summary in DIR/summary.json and .md)")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="join an existing Ray cluster (default: start a local Ray)")
    p.add_argument("--cpus-per-trial", type=positive_int, default=1, metavar="N",
                   help="CPUs (and torch threads) per trial (default 1: one trial per core)")
    p.add_argument("--max-retries", type=int, default=3, metavar="N",
                   help="restarts of a trial whose worker died or raised (default 3)")
    p.add_argument("--validation-episodes", type=positive_int, default=3, metavar="N",
                   help="validation episodes per training scenario (default 3)")
    p.add_argument("--eval-cycle", default=None, metavar="NAME|CSV",
                   help="lead cycle replacing the scenarios' in validation and evaluation "
                   "(smoke tests only: the results are not the paper's)")
    p.add_argument("--no-progress", action="store_true", help="no progress table")
    p.set_defaults(func=main)


def _options(args: argparse.Namespace) -> dict[str, Any]:
    """The grid keys given as options (they override the TOML file's)."""
    from safeacc.sweep.grid import parse_csv, parse_number_list

    raw: dict[str, Any] = {}
    if args.seeds is not None:
        raw["seeds"] = parse_number_list(args.seeds, "--seeds", integer=True)
    if args.safety is not None:
        raw["safety"] = parse_csv(args.safety, "--safety")
    if args.reward is not None:
        raw["reward"] = parse_csv(args.reward, "--reward")
    if args.mass is not None:
        raw["mass_kg"] = parse_number_list(args.mass, "--mass", integer=False)
    if args.scenario is not None:
        raw["scenario"] = parse_csv(args.scenario, "--scenario")
    for key in ("profile", "steps", "checkpoint_every", "gear_dwell_s", "shift", "truck"):
        if getattr(args, key) is not None:
            raw[key] = getattr(args, key)
    for key in ("set", "reward_set", "filter_set"):
        if getattr(args, key) is not None:
            raw[key] = getattr(args, key)
    return raw


def main(args: argparse.Namespace) -> int:
    from safeacc.io import atomic_write_json
    from safeacc.sweep.grid import grid_from_toml, make_grid
    from safeacc.sweep.runner import import_ray, local_cpus, run_trials
    from safeacc.sweep.summary import write_summary

    import_ray()  # missing: one line saying how to install it, exit 2

    if not 0 <= args.max_retries <= 100:
        raise ConfigError(f"--max-retries must be in 0..100, got {args.max_retries}")
    if args.cpus_per_trial > MAX_CPUS_PER_TRIAL:
        raise ConfigError(f"--cpus-per-trial must be <= {MAX_CPUS_PER_TRIAL}, "
                          f"got {args.cpus_per_trial}")
    if args.address is None and args.cpus_per_trial > local_cpus():
        raise ConfigError(f"--cpus-per-trial {args.cpus_per_trial}: this machine has "
                          f"{local_cpus()} (a local Ray could never start a trial)")
    raw = _options(args)
    grid = grid_from_toml(args.grid, raw) if args.grid else make_grid(raw, "options")
    overrides = {}
    if args.eval_cycle is not None:
        from safeacc.cycles import load_cycle

        load_cycle(args.eval_cycle)  # an unknown name or a bad CSV: one line, now
        overrides["cycle"] = args.eval_cycle
    # absolute: a worker of a cluster (--address) may run in another working directory
    out = check_output_dir(args.out, "--out").resolve()
    trials = [(t, out / "trials" / t.name) for t in grid.trials()]
    records = run_trials(trials, address=args.address, cpus_per_trial=args.cpus_per_trial,
                         episodes=args.validation_episodes, eval_overrides=overrides,
                         max_retries=args.max_retries, show_progress=not args.no_progress)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "sweep.json", {"trials": [t.to_dict() for t, _ in trials],
                                           "eval_overrides": overrides})
    write_summary(out, trials, records, overrides)
    failed = [r["error"] for r in records if r.get("error")]
    print((out / "summary.md").read_text().split("## Trials")[0].rstrip())
    print(f"wrote {out}/summary.json and summary.md ({len(trials) - len(failed)} of "
          f"{len(trials)} trials complete)")
    if failed:
        for msg in failed:
            print(f"safeacc: failed: {msg}")
        return 1
    return 0
