"""Options shared by `safeacc certify` and `safeacc stress`: the barrier and its settings."""

from __future__ import annotations

import argparse
from typing import Any

from safeacc.constants import K1, K2, STEP_GUARD_MARGIN_M


def barrier_kwargs(args: argparse.Namespace, barrier: str) -> dict[str, Any]:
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


def add_barrier_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--k1", type=float, default=K1, help=f"ECBF gain on h (default {K1:g})")
    p.add_argument("--k2", type=float, default=K2, help=f"ECBF gain on h' (default {K2:g})")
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
