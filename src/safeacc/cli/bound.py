"""`safeacc bound`: the fuel-optimal bound with perfect preview on a scenario or cycle."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from safeacc.bound.dp import Grid
from safeacc.bound.run import BoundResult, check_margins, check_scenario, compute_bound
from safeacc.cli.types import (
    add_env_arguments,
    add_truck_argument,
    check_json_and_plot,
    env_overrides,
    finite_float,
)
from safeacc.console import progress_bar
from safeacc.constants import AGENT_PERIOD_S, DT_SIM_S, K1, K2
from safeacc.errors import ConfigError
from safeacc.io import atomic_write_json

SUMMARY_KEYS = ("mpg", "reference_mpg", "gain_vs_reference", "resimulated_mpg",
                "resimulated_vs_dp", "resimulated_violations", "resimulated_min_gap_m",
                "mean_inrange_gap_m", "reference_mean_inrange_gap_m", "fuel_kg", "distance_m",
                "reference_mpg_in_dp_model", "max_corridor_violation_m", "ecbf_resimulated_mpg",
                "wall_s")
CORRIDOR_WARN_M = 0.05


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `bound` sub-command to the `safeacc` parser (see `safeacc.cli`)."""
    p = sub.add_parser("bound", help="fuel-optimal bound with perfect preview (DP)",
                       description="Deterministic DP for the least fuel on a scenario, never "
                       "further behind the lead than a reference controller (docs/bound.md).")
    add_env_arguments(p)
    add_truck_argument(p, None, "the truck of the reference, the DP and the re-simulation "
                       "(default: an RL reference's own, else clemson_amt)")
    p.add_argument("--reference", default="pid", metavar="pid|rl-ecbf|CHECKPOINT",
                   help="controller whose gap bounds the optimum's (default pid)")
    p.add_argument("--filter", choices=("none", "ecbf"), default=None,
                   help="env of the reference and the bound (default: the reference's usual "
                   "one, none for pid, ecbf for RL); with ecbf the DP honours the filter")
    p.add_argument("--k1", type=finite_float, default=K1, metavar="K1",
                   help=f"ECBF gain on h wherever the filter runs (default {K1:g})")
    p.add_argument("--k2", type=finite_float, default=K2, metavar="K2",
                   help=f"ECBF gain on h' (default {K2:g}); other gains: certify them first "
                   "(safeacc certify)")
    g = Grid()
    p.add_argument("--dt", type=finite_float, default=g.dt_s, metavar="S", help="stage length")
    p.add_argument("--dv", type=finite_float, default=g.dv_mps, metavar="M_S", help="speed step")
    p.add_argument("--dd", type=finite_float, default=g.dd_m, metavar="M", help="position step")
    p.add_argument("--a-min", type=finite_float, default=g.a_min_mps2, metavar="M_S2",
                   help="lowest acceleration control")
    p.add_argument("--a-max", type=finite_float, default=g.a_max_mps2, metavar="M_S2",
                   help="highest acceleration control")
    p.add_argument("--margin-z0", type=finite_float, default=1.0, metavar="M",
                   help="the DP keeps z >= z0 + this (room for the tracker)")
    p.add_argument("--margin-ref", type=finite_float, default=0.0, metavar="M",
                   help="the DP keeps z <= z_ref - this")
    p.add_argument("--no-resim", action="store_true",
                   help="skip the re-simulation through the env")
    p.add_argument("--json", metavar="OUT.json", help="write the result as one JSON object")
    p.add_argument("--plot", metavar="OUT.png",
                   help="plot speed, gap and gear of the optimum beside the reference's")
    p.add_argument("--quiet", action="store_true", help="no progress bar nor table")
    p.set_defaults(func=main)


def scenario_from_args(args: argparse.Namespace) -> tuple[Any, str]:
    """The scenario the options name (a name, or cycles with highway-eval's conditions)."""
    from safeacc.evaluate import make_env

    # validates mass, cycles and the overrides like `evaluate` does, on the truck the bound
    # drives: --truck, or an RL reference's own
    truck = args.truck or reference_truck(args.reference)
    env = make_env(args.scenario, args.cycle or (), **env_overrides(args),
                   **({"truck": truck} if truck is not None else {}))
    return env.scenario, env.scenario_name


def reference_truck(reference: str) -> str | None:
    """The truck an RL reference (a shipped name or a checkpoint) was trained on, if not the
    default preset; None for the PID or a name the bound will refuse."""
    from safeacc.bound.reference import reference_checkpoint
    from safeacc.evaluate import policy_env_kwargs

    if reference == "pid":
        return None
    try:
        path = reference_checkpoint(reference)
    except ConfigError:
        return None  # compute_bound names the bad reference
    return policy_env_kwargs(path).get("truck")


def main(args: argparse.Namespace) -> int:
    """Run `safeacc bound`: compute, print the summary, write the JSON and the plot."""
    check_json_and_plot(args)
    scenario, name = scenario_from_args(args)
    grid = Grid(args.dt, args.dv, args.dd, args.a_min, args.a_max)
    # what needs no reference run is refused before it (the PID's run takes seconds)
    check_scenario(scenario)
    check_margins(args.margin_z0, args.margin_ref)
    grid.validate_steps()
    if args.reference == "pid":  # an RL reference's period is its checkpoint's
        grid.validate(DT_SIM_S, AGENT_PERIOD_S)
    kw = dict(filter_name=args.filter, margin_z0_m=args.margin_z0,
              margin_ref_m=args.margin_ref, resim=not args.no_resim, scenario_name=name,
              ecbf_gains=(args.k1, args.k2), truck=args.truck)
    if args.quiet:
        result = compute_bound(scenario, args.reference, grid, **kw)
    else:
        result = _with_progress(scenario, args.reference, grid, kw)
    out = result.as_json()
    if not args.quiet:
        _print_summary(out)
    if (out["max_corridor_violation_m"] or 0.0) > CORRIDOR_WARN_M:
        print(f"safeacc bound: warning: the optimum leaves the reference's corridor by up to "
              f"{out['max_corridor_violation_m']:.2f} m (the reference drives where this grid's "
              "model cannot follow it; docs/bound.md)", file=sys.stderr)
    if args.json is not None:
        atomic_write_json(args.json, out, indent=2)
    if args.plot is not None:
        plot_result(result, args.plot)
    return 0


def _with_progress(scenario: Any, reference: str, grid: Grid, kw: dict[str, Any]
                   ) -> BoundResult:
    with progress_bar("DP stages (backward, then forward)") as bar:
        task = bar.add_task("dp", total=None, status="")

        def progress(done: int, total: int) -> None:
            if done == 1 or done == total or done % 20 == 0:
                bar.update(task, completed=done, total=total)

        return compute_bound(scenario, reference, grid, progress=progress, **kw)


def _print_summary(out: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"safeacc bound: {out['scenario']} ({out['mass_kg']:g} kg), "
                  f"reference {out['reference']} ({out['filter']})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in SUMMARY_KEYS:
        v = out.get(key)
        table.add_row(key, "" if v is None else f"{v:.5g}" if isinstance(v, float) else str(v))
    Console().print(table)


def plan_trace(result: BoundResult) -> dict[str, np.ndarray]:
    """The DP's own trajectory as a `run_episode`-style trace (stage ends)."""
    sol, sc = result.solution, result.scenario
    from safeacc.cycles import load_cycle

    t = sol.time_s[1:]
    cycle = result.cycle if result.cycle is not None else load_cycle(sc.cycle)
    return {"time_s": t, "gap": sol.gap_m[1:], "v_host": sol.v_mps[1:],
            "v_lead": np.asarray(cycle.speed(t)),
            "v_set": np.full(len(t), sc.v_set_mps), "gear": sol.gear[:, -1].astype(float)}


def plot_result(result: BoundResult, path: str) -> None:
    """Gap, speed and gear of the optimum (re-simulated when available) and the reference."""
    from safeacc.plots import plot_trace

    if result.resim_trace is not None:
        trace, label = result.resim_trace, "dp-bound (re-simulated)"
    else:
        trace, label = plan_trace(result), "dp-bound (plan)"
    ref = result.reference
    mpg = result.plan_metrics()["mpg"]
    title = (f"bound on {result.scenario_name}: {mpg:.3f} MPG vs {ref.name} "
             f"{ref.summary['mpg']:.3f}")
    if not ref.trace:
        raise ConfigError("the reference run has no trace to plot")
    plot_trace(trace, path, title, others={f"reference ({ref.name})": ref.trace}, label=label)
