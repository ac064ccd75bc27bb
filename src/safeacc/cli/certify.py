"""`safeacc certify`: Algorithm 1 and the plant-level worst case, or a gain search."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from safeacc.cli.barrier import add_barrier_args, barrier_kwargs, ecbf_gains
from safeacc.cli.types import add_truck_argument, check_json_and_plot, float_list
from safeacc.constants import (
    CYCLE_ACCEL_MAX_MPS2,
    FILTER_DT_MAX_S,
    FILTER_DT_MIN_S,
    GRADE_MAX,
    SPEED_MAX_MPS,
    Z0_M,
    Z0_MAX_M,
)
from safeacc.envs.scenarios import check_mass, check_number, check_range
from safeacc.errors import ConfigError
from safeacc.io import atomic_write_json
from safeacc.safety.certificate import (
    HORIZON_MAX_S,
    OFF_GRID_STARTS,
    SPEED_STEP_MPS,
    T_INF_MAX_S,
    check_duration,
    describe_start,
)

GRID = {"gap_max": 200.0, "gap_step": 2.5, "closing_step": 1.0}  # the certificate's grid

def register(sub: argparse._SubParsersAction) -> None:
    """Add `safeacc certify`."""
    p = sub.add_parser("certify", help="certify barrier gains: Algorithm 1 and a plant-level "
                                       "worst case over initial (gap, closing speed)")
    p.add_argument("--barrier", choices=("ecbf", "stopping"), default="ecbf")
    add_truck_argument(p, "clemson_amt", "certify the gains for that truck (default "
                       "clemson_amt)")
    add_barrier_args(p)
    p.add_argument("--mass", type=float, default=None, metavar="KG",
                   help="one truck mass (default: both ends of the truck's mass range; the "
                   "heaviest with --paper-worst-case)")
    p.add_argument("--grade", type=float, default=-0.05, metavar="G",
                   help="steepest downhill grade, rise over run (default -0.05)")
    p.add_argument("--v-max", type=float, default=None, metavar="M_S",
                   help="host top speed (default: the top speed on that grade, the highest "
                   "over the masses; the flat-road one with --paper-worst-case)")
    p.add_argument("--speed-step", type=float, default=None, metavar="M_S",
                   help="plant check: host start speeds every STEP m/s from 15 m/s to v_max "
                   f"(default {SPEED_STEP_MPS:g}; at least 0.5), every min(1, STEP) below")
    p.add_argument("--paper-worst-case", action="store_true",
                   help="the paper's worst case (eq. 11): the heaviest truck at its flat-road "
                   "top speed only, not the envelope over start speeds and masses")
    p.add_argument("--lead-decel", type=float, default=None, metavar="M_S2",
                   help="lead's maximum deceleration (default: largest in the shipped cycles)")
    p.add_argument("--z0", type=float, default=Z0_M, metavar="M",
                   help=f"minimum gap ({Z0_M:g} m)")
    p.add_argument("--dt", type=float, default=0.1, help="filter/physics step [s] (0.1)")
    p.add_argument("--gap-max", type=float, default=None,
                   help=f"grid: largest gap [m] ({GRID['gap_max']:g}; not with --search)")
    p.add_argument("--gap-step", type=float, default=None,
                   help=f"grid: gap step [m] ({GRID['gap_step']:g}; not with --search)")
    p.add_argument("--closing-step", type=float, default=None,
                   help=f"grid: closing step [m/s] ({GRID['closing_step']:g}; not with "
                   "--search, whose grid is 5 m x 4 m/s)")
    p.add_argument("--horizon", type=float, default=30.0,
                   help="plant: seconds simulated after the lead and host could have stopped")
    p.add_argument("--t-inf", type=float, default=60.0, help="Algorithm 1: t_inf [s]")
    p.add_argument("--off-grid", type=int, default=None, metavar="N",
                   help="plant: also N random admissible starts between the grid's points, "
                   f"half near the admissible edge (default {OFF_GRID_STARTS}; 0: none; not "
                   "with --search)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the off-grid starts (default 0; an integer >= 0)")
    p.add_argument("--search", action="store_true",
                   help="gain search: which (k1, k2) on a grid are certified")
    p.add_argument("--k1-grid", default="0.05,0.1,0.2,0.5,1,2", help="search grid for k1")
    p.add_argument("--k2-grid", default="0.5,1,2,5,10", help="search grid for k2")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if the verdict is NOT CERTIFIED (with --search: if no gain is "
                   "certified on the grid)")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="plot h(t) and the certified region")
    p.set_defaults(func=certify_main)


def _worst_case(args: argparse.Namespace) -> Any:
    from safeacc.safety.worstcase import default_worst_case
    from safeacc.truck import TruckModel, load_truck

    tm = TruckModel(load_truck(args.truck))  # an unknown name or a bad file: one line
    if args.mass is not None:  # first: a mass of 1e9 kg would show up as "v_max must be > 0"
        check_range(args.mass, "--mass", 0.0, unit=" kg")
        check_mass(tm.p, args.mass, "--mass")
    check_number(args.grade, "--grade", -GRADE_MAX, GRADE_MAX)
    for name, top, unit in (("v_max", SPEED_MAX_MPS, " m/s"),
                            ("lead_decel", CYCLE_ACCEL_MAX_MPS2, " m/s^2")):
        v = getattr(args, name)
        if v is not None:
            check_range(v, f"--{name.replace('_', '-')}", 0.0, top, unit)
    check_number(args.z0, "--z0", 0.0, Z0_MAX_M, " m")
    check_number(args.dt, "--dt", FILTER_DT_MIN_S, FILTER_DT_MAX_S, " s")
    for name in ("gap_max", "gap_step", "closing_step", "horizon", "t_inf"):
        v = getattr(args, name)
        if v is None:
            continue
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v}")
    check_duration(args.horizon, HORIZON_MAX_S, "--horizon")
    check_duration(args.t_inf, T_INF_MAX_S, "--t-inf")
    step = SPEED_STEP_MPS if args.speed_step is None else args.speed_step
    if not (math.isfinite(step) and step >= 0.5):
        raise ConfigError(f"--speed-step must be a finite number >= 0.5 m/s, got {step}")
    if args.paper_worst_case and args.speed_step is not None:
        raise ConfigError("--speed-step is the envelope's: it does not go with "
                          "--paper-worst-case (the host starts at v_max alone)")
    return tm, default_worst_case(tm, args.mass, args.grade, args.v_max, args.lead_decel,
                                  args.z0, args.dt, paper=args.paper_worst_case,
                                  speed_step_mps=step)


def certify_main(args: argparse.Namespace) -> int:
    """Run the certification (or the gain search), print the verdict, write JSON / plot."""
    from safeacc.plots import plot_certificate
    from safeacc.safety.certify import certify, default_grid, gain_search

    if args.plot is not None and args.search:
        raise ConfigError("--plot draws one certificate: it does not go with --search")
    check_json_and_plot(args)
    tm, wc = _worst_case(args)
    if args.search:
        if args.k1 is not None or args.k2 is not None:
            raise ConfigError("--k1 / --k2 do not go with --search (give --k1-grid / --k2-grid)")
        given = [f"--{k.replace('_', '-')}" for k in GRID if getattr(args, k) is not None]
        if args.off_grid is not None or args.seed is not None:
            raise ConfigError("--off-grid / --seed: the single certificate's; --search runs "
                              "on its grid alone (certify the gain it picks without --search)")
        if given:
            raise ConfigError(f"{' / '.join(given)}: the single certificate's grid; --search "
                              "runs on its own coarse grid (5 m x 4 m/s)")
        if args.barrier != "ecbf":
            raise ConfigError("--search is over ECBF gains: it does not go with --barrier "
                              f"{args.barrier}")
        rows = gain_search(float_list(args.k1_grid, "--k1-grid"),
                           float_list(args.k2_grid, "--k2-grid"), wc, tm,
                           horizon_s=args.horizon, t_inf_s=args.t_inf,
                           **barrier_kwargs(args, "ecbf"))
        _print_search(rows, wc)
        if args.json is not None:
            ok = [r for r in rows if r["algorithm1_certified"] and r["plant_certified"]]
            ok0 = [r for r in rows if r["algorithm1_certified_zero_closing"]
                   and r["plant_certified_zero_closing"]]
            atomic_write_json(args.json, {"truck": _truck_record(args.truck, tm),
                                          "worst_case": wc.to_dict(), "gains": rows,
                                          "certified": ok, "certified_zero_closing": ok0})
        certified_any = any(r["algorithm1_certified"] and r["plant_certified"] for r in rows)
        return 1 if args.check and not certified_any else 0
    grid = {k: GRID[k] if getattr(args, k) is None else getattr(args, k) for k in GRID}
    if grid["gap_max"] <= wc.z0_m:
        raise ConfigError(f"--gap-max must exceed z0 = {wc.z0_m:g} m")
    gaps, closing = default_grid(wc, grid["gap_max"], grid["gap_step"], grid["closing_step"])
    cert = certify(args.barrier, *ecbf_gains(args), wc, tm, gaps, closing,
                   horizon_s=args.horizon, t_inf_s=args.t_inf,
                   off_grid=OFF_GRID_STARTS if args.off_grid is None else args.off_grid,
                   seed=args.seed or 0, **barrier_kwargs(args, args.barrier))
    d = {"truck": _truck_record(args.truck, tm), **cert.to_dict()}
    _print_certificate({**d, "worst_case_text": wc.describe()})
    if args.json is not None:
        atomic_write_json(args.json, d)
    if args.plot is not None:
        plot_certificate(cert, args.plot)
    return 1 if args.check and not cert.certified else 0


def _truck_record(name: str, tm: Any) -> dict[str, str]:
    """Which truck the gains were certified for (preset name or the file's absolute path, as
    evaluate and train record it; sha256 of its JSON)."""
    return {"name": name, "sha256": tm.p.sha256}


def _print_certificate(d: dict[str, Any]) -> None:
    from rich.console import Console

    con = Console()
    wc = d["worst_case"]
    gains = f"K=[{d['k1']:g}, {d['k2']:g}]" if d["barrier"] == "ecbf" else "stopping barrier"
    con.print(f"[bold]safeacc certify[/bold] {gains}, truck {d['truck']['name']}: "
              f"{d['worst_case_text']}, lead decel "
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
        if a["undecided_at_t_inf"]:
            con.print(f"  Algorithm 1: {a['undecided_at_t_inf']} admissible starts safe up to "
                      "t_inf but still saturated or outside the cone there (undecided, not "
                      "certified; a longer --t-inf may decide them)")
    p = d["plant"]
    pi = p["worst_initial"]
    word = "certified" if p["grid_certified"] else "NOT certified"
    con.print(f"  plant check on the grid: {word}, min h {p['grid_min_h_m']:.3f} m (worst "
              f"admissible start: {describe_start(pi)}); safe on "
              f"{p['region']['certified_fraction_of_admissible']:.1%} of admissible starts")
    if len(p["per_start_speed_and_mass"]) > 1:
        _print_per_start(con, p["per_start_speed_and_mass"])
    off = p["off_grid"]
    if off is not None and off["samples"]:
        con.print(f"  plant check off the grid: {off['unsafe']} of {off['samples']} random "
                  f"admissible starts unsafe (seed {off['seed']}), min h {off['min_h_m']:.3f} m "
                  f"(worst: {describe_start(off['worst_initial'])})")
    if off is not None and off["samples"] < off["requested"]:
        con.print(f"  plant check off the grid: only {off['samples']} of the {off['requested']} "
                  "starts asked for are admissible in the grid's ranges")
    reg = p["region"]
    j = int(np.argmin(np.abs(np.asarray(reg["closing_mps"]))))
    g0 = reg["min_safe_gap_m_per_closing"][j]
    con.print(f"  plant: smallest safe initial gap at zero closing speed: "
              f"{'none in grid' if g0 is None else f'{g0:g} m'}")
    verdict = "[green]CERTIFIED[/green]" if d["certified"] else "[red]NOT CERTIFIED[/red]"
    con.print(f"  verdict: {verdict}, min h = {d['min_h_m']:.3f} m")


def _print_per_start(con: Any, rows: list[dict[str, Any]]) -> None:
    from rich.table import Table

    t = Table(title="plant check per start (admissible starts)")
    for c in ("host [m/s]", "mass [kg]", "min h [m]", "safe", "min safe gap @0 [m]"):
        t.add_column(c, justify="right")
    for r in rows:
        g = r["min_safe_gap_m_at_zero_closing"]
        t.add_row(f"{r['v_host_mps']:g}", f"{r['mass_kg']:g}",
                  "-" if r["min_h_m"] is None else f"{r['min_h_m']:.3f}",
                  "-" if r["safe_fraction"] is None else f"{r['safe_fraction']:.0%}",
                  "none" if g is None else f"{g:g}")
    con.print(t)


def _print_search(rows: list[dict[str, Any]], wc: Any) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"gain search: {wc.describe()}, lead decel "
                    f"{wc.lead_decel_mps2:.2f} m/s^2 (grid: admissible starts; @0: zero "
                    "closing speed only)")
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
