"""`safeacc certify` (Algorithm 1 + plant worst case, gain search) and `safeacc stress`."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.errors import ConfigError
from safeacc.io import atomic_write_text


# ---------------------------------------------------------------- output helpers
def write_json_atomic(obj: Any, path: str | Path) -> None:
    """JSON to a temp file in the target directory, then os.replace (never half-written)."""
    atomic_write_text(path, json.dumps(_jsonable(obj), indent=1, allow_nan=True) + "\n")


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        x = float(o)
        return x if math.isfinite(x) else None  # strict JSON: no Infinity / NaN
    return o


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got '{text}'") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected finite numbers, got '{text}'")
    return vals


def _barrier_kwargs(args: argparse.Namespace, barrier: str) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if args.margin is not None:
        kw["margin_m"] = args.margin
    if barrier == "ecbf":
        if args.no_step_guard:
            kw["step_guard"] = False
    else:
        if args.alpha is not None:
            kw["alpha"] = args.alpha
        if args.assumed_lead_decel is not None:
            kw["lead_decel_mps2"] = args.assumed_lead_decel
    return kw


def _add_barrier_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--k1", type=float, default=0.2, help="ECBF gain on h (default 0.2)")
    p.add_argument("--k2", type=float, default=5.0, help="ECBF gain on h' (default 5)")
    p.add_argument("--no-step-guard", action="store_true",
                   help="ECBF: drop the one-step gap guard z(k+1) >= z0 + margin (bare paper "
                        "condition)")
    p.add_argument("--margin", type=float, default=None, metavar="M",
                   help="gap margin of the one-step guard / stopping barrier (default 0.02 m)")
    p.add_argument("--alpha", type=float, default=None,
                   help="stopping barrier: decay rate of h_s per second (default 1)")
    p.add_argument("--assumed-lead-decel", type=float, default=None, metavar="M_S2",
                   help="stopping barrier: the lead's maximum deceleration it assumes "
                        "(default 5 m/s^2)")


# ---------------------------------------------------------------- certify
def register_certify(sub: argparse._SubParsersAction) -> None:
    """Add `safeacc certify`."""
    p = sub.add_parser("certify", help="certify barrier gains: Algorithm 1 and a plant-level "
                                       "worst case over initial (gap, closing speed)")
    p.add_argument("--barrier", choices=("ecbf", "stopping"), default="ecbf")
    _add_barrier_args(p)
    p.add_argument("--mass", type=float, default=None, metavar="KG",
                   help="truck mass (default: heaviest, 10000 kg)")
    p.add_argument("--grade", type=float, default=-0.05, metavar="G",
                   help="steepest downhill grade, rise over run (default -0.05)")
    p.add_argument("--v-max", type=float, default=None, metavar="M_S",
                   help="host top speed (default: flat-road top speed at that mass)")
    p.add_argument("--lead-decel", type=float, default=None, metavar="M_S2",
                   help="lead's maximum deceleration (default: largest in the shipped cycles)")
    p.add_argument("--z0", type=float, default=5.0, metavar="M", help="minimum gap (5 m)")
    p.add_argument("--dt", type=float, default=0.1, help="filter/physics step [s] (0.1)")
    p.add_argument("--gap-max", type=float, default=200.0, help="grid: largest gap [m]")
    p.add_argument("--gap-step", type=float, default=2.5, help="grid: gap step [m]")
    p.add_argument("--closing-step", type=float, default=1.0, help="grid: closing step [m/s]")
    p.add_argument("--horizon", type=float, default=30.0,
                   help="plant: seconds simulated after the lead and host could have stopped")
    p.add_argument("--t-inf", type=float, default=60.0, help="Algorithm 1: t_inf [s]")
    p.add_argument("--search", action="store_true",
                   help="gain search: which (k1, k2) on a grid are certified")
    p.add_argument("--k1-grid", default="0.05,0.1,0.2,0.5,1,2", help="search grid for k1")
    p.add_argument("--k2-grid", default="0.5,1,2,5,10", help="search grid for k2")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="plot h(t) and the certified region")
    p.set_defaults(func=certify_main)


def _worst_case(args: argparse.Namespace) -> Any:
    from safeacc.safety.certify import default_worst_case
    from safeacc.truck import TruckModel

    for name in ("mass", "v_max", "lead_decel"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v}")
    for name in ("gap_step", "closing_step", "horizon", "t_inf"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    tm = TruckModel()
    return tm, default_worst_case(tm, args.mass, args.grade, args.v_max, args.lead_decel,
                                  args.z0, args.dt)


def certify_main(args: argparse.Namespace) -> int:
    """Run the certification (or the gain search), print the verdict, write JSON / plot."""
    from safeacc.safety.certify import certify, default_grid, gain_search, plot_certificate

    tm, wc = _worst_case(args)
    if args.gap_max <= wc.z0_m:
        raise ConfigError(f"--gap-max must exceed z0 = {wc.z0_m:g} m")
    if args.search:
        rows = gain_search(_floats(args.k1_grid, "--k1-grid"), _floats(args.k2_grid, "--k2-grid"),
                           wc, tm, horizon_s=args.horizon, t_inf_s=args.t_inf)
        _print_search(rows, wc)
        if args.json:
            ok = [r for r in rows if r["algorithm1_certified"] and r["plant_certified"]]
            ok0 = [r for r in rows if r["algorithm1_certified_zero_closing"]
                   and r["plant_certified_zero_closing"]]
            write_json_atomic({"worst_case": wc.__dict__, "gains": rows, "certified": ok,
                               "certified_zero_closing": ok0}, args.json)
        return 0
    gaps, closing = default_grid(wc, args.gap_max, args.gap_step, args.closing_step)
    cert = certify(args.barrier, args.k1, args.k2, wc, tm, gaps, closing,
                   horizon_s=args.horizon, t_inf_s=args.t_inf,
                   **_barrier_kwargs(args, args.barrier))
    d = cert.to_dict()
    _print_certificate(d)
    if args.json:
        write_json_atomic(d, args.json)
    if args.plot:
        plot_certificate(cert, args.plot)
    return 0


def _print_certificate(d: dict[str, Any]) -> None:
    from rich.console import Console

    con = Console()
    wc = d["worst_case"]
    gains = f"K=[{d['k1']:g}, {d['k2']:g}]" if d["barrier"] == "ecbf" else "stopping barrier"
    con.print(f"[bold]safeacc certify[/bold] {gains}: mass {wc['mass_kg']:g} kg, grade "
              f"{wc['grade']:g}, v_max {wc['v_max_mps']:.2f} m/s, lead decel "
              f"{wc['lead_decel_mps2']:.3f} m/s^2, z0 {wc['z0_m']:g} m, dt {wc['dt_s']:g} s")
    con.print(f"  eq. (11) bounds: mu_Tmax_xrm = {wc['mu_tmax_xrm_mps2']:.3f}, "
              f"mu_Tmin_xrm = {wc['mu_tmin_xrm_mps2']:.3f} m/s^2")
    if "algorithm1" in d:
        a = d["algorithm1"]
        ai = a["worst_initial"]
        con.print(f"  Algorithm 1: {'certified' if a['certified'] else 'NOT certified'}, min h "
                  f"{a['min_h_m']:.3f} m (worst admissible start: gap {ai['gap_m']:g} m, "
                  f"closing {ai['closing_mps']:g} m/s); safe on "
                  f"{a['region']['certified_fraction_of_admissible']:.1%} of admissible starts")
    p = d["plant"]
    pi = p["worst_initial"]
    con.print(f"  plant check: {'certified' if p['certified'] else 'NOT certified'}, min h "
              f"{p['min_h_m']:.3f} m (worst admissible start: gap {pi['gap_m']:g} m, closing "
              f"{pi['closing_mps']:g} m/s, gear request {pi['gear_request']}); safe on "
              f"{p['region']['certified_fraction_of_admissible']:.1%} of admissible starts")
    reg = p["region"]
    j = int(np.argmin(np.abs(np.asarray(reg["closing_mps"]))))
    g0 = reg["min_safe_gap_m_per_closing"][j]
    con.print(f"  plant: smallest safe initial gap at zero closing speed: "
              f"{'none in grid' if g0 is None else f'{g0:g} m'}")
    verdict = "[green]CERTIFIED[/green]" if d["certified"] else "[red]NOT CERTIFIED[/red]"
    con.print(f"  verdict: {verdict}, min h = {d['min_h_m']:.3f} m")


def _print_search(rows: list[dict[str, Any]], wc: Any) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"gain search: {wc.mass_kg:g} kg, grade {wc.grade:g}, v_max "
                    f"{wc.v_max_mps:.1f} m/s, lead decel {wc.lead_decel_mps2:.2f} m/s^2 "
                    "(grid: admissible starts; @0: zero closing speed only)")
    for c in ("k1", "k2", "Alg.1 grid", "Alg.1 @0", "plant grid", "plant @0",
              "plant min h @0 [m]", "safe frac", "min safe gap @0 [m]"):
        t.add_column(c, justify="right")
    yes = {True: "yes", False: "no"}
    for r in rows:
        g = r["min_safe_gap_m_at_zero_closing"]
        t.add_row(f"{r['k1']:g}", f"{r['k2']:g}", yes[r["algorithm1_certified"]],
                  yes[r["algorithm1_certified_zero_closing"]], yes[r["plant_certified"]],
                  yes[r["plant_certified_zero_closing"]],
                  f"{r['plant_min_h_m_zero_closing']:.2f}", f"{r['plant_safe_fraction']:.2f}",
                  "-" if g is None else f"{g:g}")
    Console().print(t)


# ---------------------------------------------------------------- stress
def register_stress(sub: argparse._SubParsersAction) -> None:
    """Add `safeacc stress`."""
    from safeacc.cycles import SHIPPED
    from safeacc.safety.stress import DEFAULT_MASSES, FILTERS, POLICIES

    p = sub.add_parser("stress", help="drive TruckACCEnv with a random explorer and count "
                                      "gap violations and collisions")
    p.add_argument("--filter", choices=FILTERS, default="ecbf",
                   help="safety filter (ecbf: the barrier of --barrier; stopping = "
                        "--filter ecbf --barrier stopping; none)")
    p.add_argument("--barrier", choices=("ecbf", "stopping"), default="ecbf")
    p.add_argument("--policy", choices=POLICIES, default="random",
                   help="random: uniform torque and gear actions; throttle: full traction, "
                        "random gears")
    p.add_argument("--episodes", type=int, default=3,
                   help="episodes per (cycle, mass); 3 x 6 cycles x 6 masses = 1.14e6 sim steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cycle", nargs="+", default=list(SHIPPED), metavar="NAME_OR_CSV")
    p.add_argument("--mass", nargs="+", type=float, default=list(DEFAULT_MASSES), metavar="KG")
    p.add_argument("--gap-min", type=float, default=5.5, help="initial gap drawn uniformly "
                                                             "in [gap-min, gap-max] m")
    p.add_argument("--gap-max", type=float, default=300.0)
    p.add_argument("--max-steps", type=int, default=None, help="cap env steps per episode")
    p.add_argument("--workers", type=int, default=1, help="worker processes (same numbers)")
    _add_barrier_args(p)
    p.add_argument("--check", action="store_true",
                   help="exit 1 if any violation or collision happened")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", metavar="OUT.json", help="write the counts as JSON")
    p.set_defaults(func=stress_main)


def stress_main(args: argparse.Namespace) -> int:
    """Run the stress test with a progress bar, print the counts, write JSON; 1 on --check."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from safeacc.cycles import load_cycle
    from safeacc.safety.stress import StressConfig, run_stress

    for m in args.mass:
        if not (math.isfinite(m) and m > 0):
            raise ConfigError(f"--mass must be finite and > 0 kg, got {m:g}")
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    for c in args.cycle:
        load_cycle(c)  # a bad name or CSV fails here with its own message
    barrier = "stopping" if args.filter == "stopping" else args.barrier
    cfg = StressConfig(filter=args.filter, barrier=barrier, policy=args.policy,
                       episodes=args.episodes, seed=args.seed, cycles=tuple(args.cycle),
                       masses=tuple(float(m) for m in args.mass),
                       gap_range_m=(args.gap_min, args.gap_max), k1=args.k1, k2=args.k2,
                       barrier_kwargs=(_barrier_kwargs(args, barrier)
                                       if args.filter != "none" else {}),
                       max_env_steps=args.max_steps)
    n_tasks = len(cfg.cycles) * len(cfg.masses) * cfg.episodes
    err = Console(stderr=True)
    totals = {"sim": 0, "viol": 0, "coll": 0}
    with Progress(TextColumn("[bold]stress[/bold] {task.description}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=err, disable=args.quiet, transient=False) as prog:
        task = prog.add_task("", total=n_tasks)

        def tick(st: Any) -> None:
            totals["sim"] += st.sim_steps
            totals["viol"] += st.violations
            totals["coll"] += st.collisions
            prog.update(task, advance=1, description=(
                f"{totals['sim']:,} sim steps, {totals['viol']} violations, "
                f"{totals['coll']} collisions"))

        out = run_stress(cfg, workers=args.workers, progress=tick)
    con = Console()
    con.print(f"[bold]safeacc stress[/bold] filter={args.filter}"
              f"{'' if args.filter == 'none' else f' barrier={barrier}'} policy={args.policy} "
              f"episodes={out['episodes']} seed={args.seed}")
    con.print(f"  sim steps {out['sim_steps']:,} (env steps {out['env_steps']:,}) in "
              f"{out['wall_time_s']:.1f} s ({out['sim_steps_per_s']:,.0f} sim steps/s)")
    con.print(f"  violations {out['violations']}, collisions {out['collisions']}, "
              f"interventions {out['interventions']:,}, infeasible {out['infeasible']:,}, "
              f"min gap {out['min_gap_m']:.3f} m")
    if args.json:
        write_json_atomic(out, args.json)
    if args.check and (out["violations"] or out["collisions"]):
        print(f"safeacc: stress check failed: {out['violations']} violations, "
              f"{out['collisions']} collisions", file=sys.stderr)
        return 1
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `certify` and `stress` sub-commands."""
    register_certify(sub)
    register_stress(sub)
