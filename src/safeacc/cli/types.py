"""argparse types and option groups shared by the `safeacc` commands."""

from __future__ import annotations

import argparse
import math
from typing import Any

from safeacc.envs.scenarios import SCENARIOS
from safeacc.errors import ConfigError


def check_json_and_plot(args: argparse.Namespace) -> None:
    """--json and --plot, where given, can be written (before any computation) and are two
    different files (the figure would silently replace the JSON)."""
    from pathlib import Path

    from safeacc.io import check_output_file

    if args.json is not None:
        check_output_file(args.json, "--json")
    if args.plot is not None:
        from safeacc.plots import check_plot_path

        check_plot_path(args.plot)
        if args.json is not None and Path(args.json).resolve() == Path(args.plot).resolve():
            raise ConfigError(f"--json and --plot name the same file {args.plot}")


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"'{text}' is not finite")
    return x


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (counts of steps, seeds, processes)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def truck_arg(text: str) -> str:
    """argparse type: a truck preset name, or a JSON file of the preset's layout, loaded and
    checked here (one line naming the field if it is bad); a file is returned as an absolute
    path, so a run that records it can be resumed or evaluated from another directory."""
    from pathlib import Path

    from safeacc.errors import SafeACCError
    from safeacc.truck import TRUCK_PRESETS, load_truck

    try:
        load_truck(text)
    except SafeACCError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text if text in TRUCK_PRESETS else str(Path(text).resolve())


def add_truck_argument(p: argparse.ArgumentParser, default: str | None, what: str) -> None:
    """`--truck PRESET|FILE.json` (see `truck_arg`); `what` ends the help text."""
    p.add_argument("--truck", type=truck_arg, default=default, metavar="PRESET|FILE.json",
                   help=f"truck preset (clemson_amt) or a JSON file of its layout: {what}")


def float_list(text: str, what: str) -> list[float]:
    """'a,b,c' -> finite floats (ConfigError naming `what` otherwise)."""
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got '{text}'") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected finite numbers, got '{text}'")
    return vals


def add_env_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds an evaluation env."""
    p.add_argument("--scenario", choices=sorted(SCENARIOS), help="named scenario")
    p.add_argument("--cycle", action="append", metavar="NAME_OR_CSV",
                   help="lead drive cycle (repeat to concatenate); the other settings are "
                   "--scenario's, highway-eval's by default (v_set 25 m/s, 9 t, 1500 m gap)")
    p.add_argument("--v-set", type=finite_float, metavar="M_S", help="driver set speed")
    p.add_argument("--mass", type=finite_float, metavar="KG", help="truck mass")
    p.add_argument("--initial-gap", type=finite_float, metavar="M", help="initial gap")
    p.add_argument("--grade", type=finite_float, metavar="G", help="road grade (rise/run)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="episode seed (>= 0)")


def env_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario fields set by `add_env_arguments`' options (None where not given)."""
    return {"v_set_mps": args.v_set, "mass_kg": args.mass, "initial_gap_m": args.initial_gap,
            "grade": args.grade}
