"""`safeacc evaluate`: run a controller over a scenario or cycle, report the paper's metrics."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, cast

from safeacc.cli.types import (
    add_env_arguments,
    add_truck_argument,
    check_json_and_plot,
    env_overrides,
    finite_float,
)
from safeacc.constants import K1, K2
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.core import SHIFT_MODES
from safeacc.errors import ConfigError
from safeacc.evaluate import (
    CONTROLLER_NAMES,
    default_filter,
    evaluate,
    make_env,
    policy_env_kwargs,
    resolve_checkpoint,
)
from safeacc.io import atomic_write_json
from safeacc.truck import TRUCK_PRESETS

TABLE_KEYS = ("truck", "mass_kg", "filter", "shift", "mpg", "mean_inrange_gap_m", "min_gap_m",
              "violations", "collisions", "interventions", "infeasible", "shifts", "distance_m",
              "fuel_kg", "steps", "mean_speed_error_out_of_range_mps")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="run a controller on a scenario and report metrics")
    p.add_argument("--controller", default="pid",
                   help=f"controller: {', '.join(CONTROLLER_NAMES)} (rl needs --checkpoint)")
    p.add_argument("--checkpoint", metavar="PATH",
                   help="policy checkpoint (rl controllers; rl-ecbf, rl-reward-shaping and "
                   "rl-ecbf-eco default to the shipped policy with the lowest seed)")
    p.add_argument("--filter", choices=("none", "ecbf", "stopping"), default=None,
                   help="safety filter at every physics step (default: the one the checkpoint "
                   "was trained with, its settings too; none for pid)")
    p.add_argument("--k1", type=finite_float, default=None,
                   help=f"ECBF gain on h (default {K1:g}; certify others first: safeacc certify)")
    p.add_argument("--k2", type=finite_float, default=None,
                   help=f"ECBF gain on h' (default {K2:g})")
    p.add_argument("--shift", choices=SHIFT_MODES, default=None,
                   help="who picks the gear: the controller or the economy gearbox for its "
                   "torque (default: the checkpoint's own setting; agent for the PID)")
    p.add_argument("--gear-dwell", type=finite_float, default=None, metavar="S",
                   help="refuse downshifts for S seconds after an upshift (default: the "
                   "checkpoint's own setting; 0 for the PID)")
    add_env_arguments(p)
    add_truck_argument(p, None, "the truck driven (default: the one the checkpoint was trained "
                       "on; clemson_amt for the PID)")
    p.add_argument("--json", metavar="OUT.json", help="write the metrics as one JSON object")
    p.add_argument("--plot", metavar="OUT.png", help="plot gap, speeds and gear over time")
    p.set_defaults(func=main)


def print_table(rows: list[dict[str, Any]], title: str) -> None:
    """Metrics as rows, runs as columns: stays readable in an 80-column terminal."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    for r in rows:
        table.add_column(f"{r['controller']}\n{r['scenario']}", justify="right")
    for key in TABLE_KEYS:
        cells = [r.get(key, "") for r in rows]
        cells = [_truck_cell(c) if isinstance(c, dict) and "name" in c else c for c in cells]
        table.add_row(key, *[_cell(c) for c in cells])
    if any(_cell(r.get("mean_inrange_gap_m")) == "n/a" for r in rows):
        table.caption = "n/a: the lead was never within sensor range"
    Console().print(table)


def _truck_cell(truck: dict[str, Any]) -> str:
    """A preset's name, or a file's name and sha256 prefix (two truck.json files in different
    folders differ there; the JSON has the path)."""
    name = str(truck["name"])
    if name in TRUCK_PRESETS:
        return name
    return f"{Path(name).name} {str(truck.get('sha256', ''))[:12]}".strip()


def _cell(c: Any) -> str:
    """A metric as table text; an undefined mean (NaN, null in the JSON) is "n/a"."""
    if isinstance(c, float):
        return "n/a" if math.isnan(c) else f"{c:.4g}"
    return "n/a" if c is None else str(c)


def main(args: argparse.Namespace) -> int:
    check_json_and_plot(args)
    checkpoint = resolve_checkpoint(args.controller, args.checkpoint)
    filt: Any = (args.filter if args.filter is not None
                 else default_filter(args.controller, checkpoint))
    if args.k1 is not None or args.k2 is not None:
        barrier = filt.get("barrier") if isinstance(filt, dict) else filt
        if barrier != "ecbf":
            raise ConfigError(f"--k1 / --k2 are the ECBF filter's gains; the filter here is "
                              f"{barrier or 'none'} (give --filter ecbf)")
        filt = {**(filt if isinstance(filt, dict) else {"barrier": "ecbf"}),
                **({"k1": args.k1} if args.k1 is not None else {}),
                **({"k2": args.k2} if args.k2 is not None else {})}
    gearbox = policy_env_kwargs(checkpoint, {  # the policy's own, unless the options say
        **({"shift": args.shift} if args.shift is not None else {}),
        **({"gear_dwell_s": args.gear_dwell} if args.gear_dwell is not None else {}),
        **({"truck": args.truck} if args.truck is not None else {})})
    env = make_env(args.scenario, args.cycle or (), filter=filt, **env_overrides(args),
                   **gearbox)
    row, trace = evaluate(args.controller, env, checkpoint, args.seed)
    print_table([row], f"safeacc evaluate: {row['controller']} on {row['scenario']}")
    if args.json is not None:
        atomic_write_json(args.json, row, indent=2)
    if args.plot is not None:
        from safeacc.plots import plot_trace

        base = cast(TruckACCEnv, env.unwrapped)
        plot_trace(trace, args.plot, f"{args.controller} on {row['scenario']}", z_sr=base.z_sr,
                   z0=base.z0)
    return 0
