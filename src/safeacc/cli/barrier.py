"""Options shared by `safeacc certify` and `safeacc stress`: the barrier and its settings."""

from __future__ import annotations

import argparse
from typing import Any

from safeacc.constants import K1, K2, STEP_GUARD_MARGIN_M
from safeacc.errors import ConfigError


def barrier_kwargs(args: argparse.Namespace, barrier: str | None) -> dict[str, Any]:
    """The barrier's settings from the options (`barrier` None: no filter). An option of
    another barrier, or of a filter where there is none, is a ConfigError, not ignored."""
    given = {"--k1": args.k1 is not None, "--k2": args.k2 is not None,
             "--no-step-guard": args.no_step_guard, "--margin": args.margin is not None,
             "--alpha": args.alpha is not None,
             "--assumed-lead-decel": args.assumed_lead_decel is not None}
    owner, options = {
        None: ("a safety filter, and with --filter none there is none", tuple(given)),
        "ecbf": ("the stopping barrier (give --barrier stopping)",
                 ("--alpha", "--assumed-lead-decel")),
        "stopping": ("the ECBF (give --barrier ecbf)", ("--k1", "--k2", "--no-step-guard")),
    }[barrier]
    wrong = [name for name in options if given[name]]
    if wrong:
        verb = "is a setting" if len(wrong) == 1 else "are settings"
        raise ConfigError(f"{' / '.join(wrong)} {verb} of {owner}")
    kw: dict[str, Any] = {}
    if args.margin is not None:
        kw["margin_m"] = args.margin
    if barrier == "ecbf":
        if args.no_step_guard:
            kw["step_guard"] = False
    elif barrier == "stopping":
        if args.alpha is not None:
            kw["alpha"] = args.alpha
        if args.assumed_lead_decel is not None:
            kw["lead_decel_mps2"] = args.assumed_lead_decel
    return kw


def ecbf_gains(args: argparse.Namespace) -> tuple[float, float]:
    """(k1, k2): the options' or the SPEC's defaults."""
    return (K1 if args.k1 is None else args.k1, K2 if args.k2 is None else args.k2)


def add_barrier_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--k1", type=float, default=None, help=f"ECBF gain on h (default {K1:g})")
    p.add_argument("--k2", type=float, default=None, help=f"ECBF gain on h' (default {K2:g})")
    p.add_argument("--no-step-guard", action="store_true",
                   help="ECBF: drop the one-step gap guard z(k+1) >= z0 + margin (bare paper "
                        "condition)")
    p.add_argument("--margin", type=float, default=None, metavar="M",
                   help="gap margin of the one-step guard / stopping barrier (default "
                        f"{STEP_GUARD_MARGIN_M:g} m)")
    p.add_argument("--alpha", type=float, default=None,
                   help="stopping barrier: decay rate of h_s per second (default 1)")
    p.add_argument("--assumed-lead-decel", type=float, default=None, metavar="M_S2",
                   help="stopping barrier: the lead's maximum deceleration it assumes "
                        "(default 5 m/s^2)")
