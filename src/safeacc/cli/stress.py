"""`safeacc stress`: a random explorer drives the env over cycles and masses; count violations."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from safeacc.cli.barrier import add_barrier_args, barrier_kwargs, ecbf_gains
from safeacc.cli.types import add_truck_argument, non_negative_int, positive_int
from safeacc.errors import ConfigError
from safeacc.io import atomic_write_json, check_output_file

MAX_WORKERS = 64  # worker processes (each a full Python with numpy)


def register(sub: argparse._SubParsersAction) -> None:
    """Add `safeacc stress`."""
    from safeacc.cycles import SHIPPED
    from safeacc.safety.stress import DEFAULT_MASSES, FILTERS, POLICIES

    p = sub.add_parser("stress", help="drive TruckACCEnv with a random explorer and count "
                                      "gap violations and collisions")
    p.add_argument("--filter", choices=FILTERS, default="ecbf",
                   help="safety filter (ecbf: the barrier of --barrier; stopping = "
                        "--filter ecbf --barrier stopping; none)")
    p.add_argument("--barrier", choices=("ecbf", "stopping"), default=None,
                   help="the barrier of --filter ecbf (default ecbf)")
    p.add_argument("--policy", choices=POLICIES, default="random",
                   help="random: uniform torque and gear actions; throttle: full traction, "
                        "random gears")
    p.add_argument("--episodes", type=positive_int, default=3,
                   help="episodes per (cycle, mass); 3 x 6 cycles x 6 masses = 1.14e6 sim steps")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--cycle", nargs="+", action="extend", default=None, metavar="NAME_OR_CSV",
                   help="cycles, each its own task (repeatable; a+b joins two; default the six "
                   f"shipped: {', '.join(SHIPPED)})")
    p.add_argument("--mass", nargs="+", action="extend", type=float, default=None, metavar="KG",
                   help="masses, each its own task (repeatable; default "
                   f"{', '.join(f'{m:g}' for m in DEFAULT_MASSES)})")
    p.add_argument("--gap-min", type=float, default=5.5, help="initial gap drawn uniformly "
                                                             "in [gap-min, gap-max] m")
    p.add_argument("--gap-max", type=float, default=300.0)
    p.add_argument("--max-steps", type=positive_int, default=None,
                   help="cap env steps per episode")
    p.add_argument("--workers", type=positive_int, default=1,
                   help=f"worker processes, at most {MAX_WORKERS} (same numbers)")
    add_barrier_args(p)
    add_truck_argument(p, "clemson_amt", "the truck driven (default clemson_amt)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if any violation or collision happened")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", metavar="OUT.json", help="write the counts as JSON")
    p.set_defaults(func=stress_main)


def stress_main(args: argparse.Namespace) -> int:
    """Run the stress test with a progress bar, print the counts, write JSON; 1 on --check."""
    from rich.console import Console

    from safeacc.console import progress_bar
    from safeacc.cycles import SHIPPED, load_cycle
    from safeacc.envs.scenarios import check_mass
    from safeacc.safety.stress import DEFAULT_MASSES, StressConfig, run_stress
    from safeacc.truck import load_truck

    if args.json is not None:
        check_output_file(args.json, "--json")
    args.cycle = list(SHIPPED) if args.cycle is None else args.cycle
    args.mass = list(DEFAULT_MASSES) if args.mass is None else args.mass
    if args.barrier is not None and (args.filter == "none" or (
            args.filter == "stopping" and args.barrier != "stopping")):
        raise ConfigError(f"--barrier {args.barrier} is the barrier of --filter ecbf: it does "
                          f"not go with --filter {args.filter}")
    args.barrier = args.barrier or "ecbf"
    truck = load_truck(args.truck)
    for m in args.mass:
        if not (math.isfinite(m) and m > 0):
            raise ConfigError(f"--mass must be finite and > 0 kg, got {m:g}")
        check_mass(truck, m, "--mass")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise ConfigError(f"--workers must be in 1..{MAX_WORKERS}, got {args.workers}")
    for c in args.cycle:
        load_cycle(c)  # a bad name or CSV fails here with its own message
    barrier = "stopping" if args.filter == "stopping" else args.barrier
    settings = barrier_kwargs(args, barrier if args.filter != "none" else None)
    k1, k2 = ecbf_gains(args)
    cfg = StressConfig(filter=args.filter, barrier=barrier, policy=args.policy,
                       episodes=args.episodes, seed=args.seed, cycles=tuple(args.cycle),
                       masses=tuple(float(m) for m in args.mass),
                       gap_range_m=(args.gap_min, args.gap_max), k1=k1, k2=k2,
                       barrier_kwargs=settings,
                       max_env_steps=args.max_steps, truck=args.truck)
    n_tasks = len(cfg.cycles) * len(cfg.masses) * cfg.episodes
    totals = {"sim": 0, "viol": 0, "coll": 0}
    with progress_bar("stress", disable=args.quiet) as prog:
        task = prog.add_task("", total=n_tasks, status="")

        def tick(st: Any) -> None:
            totals["sim"] += st.sim_steps
            totals["viol"] += st.violations
            totals["coll"] += st.collisions
            prog.update(task, advance=1, status=(
                f"{totals['sim']:,} sim steps, {totals['viol']} violations, "
                f"{totals['coll']} collisions"))

        out = run_stress(cfg, workers=args.workers, progress=tick)
    con = Console()
    con.print(f"[bold]safeacc stress[/bold] filter={args.filter}"
              f"{'' if args.filter == 'none' else f' barrier={barrier}'} policy={args.policy} "
              f"episodes={out['episodes']} seed={args.seed} truck={truck.name}")
    con.print(f"  sim steps {out['sim_steps']:,} (env steps {out['env_steps']:,}) in "
              f"{out['wall_time_s']:.1f} s ({out['sim_steps_per_s']:,.0f} sim steps/s)")
    con.print(f"  violations {out['violations']}, collisions {out['collisions']}, "
              f"interventions {out['interventions']:,}, infeasible {out['infeasible']:,}, "
              f"min gap {out['min_gap_m']:.3f} m")
    if args.json is not None:
        atomic_write_json(args.json, out)
    if args.check and (out["violations"] or out["collisions"]):
        print(f"safeacc: stress check failed: {out['violations']} violations, "
              f"{out['collisions']} collisions", file=sys.stderr)
        return 1
    return 0
