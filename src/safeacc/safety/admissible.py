"""What a safety filter accepts as a state, and the braking it applies to anything else.

Admissible: every field finite, gap in [0, FILTER_GAP_MAX_M], host and lead speed in
[0, FILTER_SPEED_MAX_MPS], |a_l| <= FILTER_ACCEL_MAX_MPS2, mass within the truck preset's
plausible range (`TruckParams.plausible_mass_kg`), |grade| <= GRADE_MAX, gear an integer in
1..n_gears, dt in [FILTER_DT_MIN_S, FILTER_DT_MAX_S]. These are wider than anything the env
produces from plausible inputs (docs/physics.md), so they catch only broken callers and
broken states; docs/safety.md section 1.3 says what such a row gets.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from safeacc.constants import (
    FILTER_ACCEL_MAX_MPS2,
    FILTER_DT_MAX_S,
    FILTER_DT_MIN_S,
    FILTER_GAP_MAX_M,
    FILTER_SPEED_MAX_MPS,
    GRADE_MAX,
)
from safeacc.truck import TruckModel

if TYPE_CHECKING:
    from safeacc.safety.barriers import FollowState


def engine_brake_floor(truck: TruckModel) -> float:
    """The strongest engine braking at the wheels [N m, < 0] over every speed up to
    FILTER_SPEED_MAX_MPS and every gear valid there (the speeds where a gear's range starts
    or ends included): T_min less the service brakes, at its most negative."""
    edges = [truck.w_idle * truck.r_w / truck.ratios, truck.w_max * truck.r_w / truck.ratios]
    v = np.unique(np.concatenate([np.arange(0.0, FILTER_SPEED_MAX_MPS + 1e-9, 0.05), *edges,
                                  *(e - 1e-7 for e in edges)]))
    v = v[(v >= 0.0) & (v <= FILTER_SPEED_MAX_MPS)]
    gears = np.arange(1, truck.p.n_gears + 1)
    lo, hi = truck.valid_gear_range(v)
    t_min, _ = truck.traction_limits(v[:, None], gears, 0.0)  # mass 0: no service brakes
    valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
    return float(np.min(np.where(valid, t_min, np.inf)))


def field_checks(state: FollowState, mass_range_kg: tuple[float, float], n_gears: int
                 ) -> tuple[np.ndarray, dict[str, Any]]:
    """(admissible mask over the broadcast fields, each field's mask and float value)."""
    f: dict[str, Any] = {}
    lo_m, hi_m = mass_range_kg
    for key, x, lo, hi in (("gap", state.gap_m, 0.0, FILTER_GAP_MAX_M),
                           ("v_host", state.v_host_mps, 0.0, FILTER_SPEED_MAX_MPS),
                           ("v_lead", state.v_lead_mps, 0.0, FILTER_SPEED_MAX_MPS),
                           ("accel", state.lead_accel_mps2, -FILTER_ACCEL_MAX_MPS2,
                            FILTER_ACCEL_MAX_MPS2),
                           ("mass", state.mass_kg, lo_m, hi_m),
                           ("grade", state.grade, -GRADE_MAX, GRADE_MAX),
                           ("gear", state.gear, 1.0, float(n_gears))):
        a = np.asarray(x, dtype=float)
        f[key + "_val"] = a
        f[key] = (a >= lo) & (a <= hi)  # False for NaN
    f["gear"] = f["gear"] & (f["gear_val"] == np.floor(f["gear_val"]))
    f["dt"] = dt_admissible(state)
    ok = f["gap"] & f["v_host"] & f["v_lead"] & f["accel"] & f["mass"] & f["grade"] & f["gear"]
    return ok & f["dt"], f


def dt_admissible(state: FollowState) -> bool:
    """dt is one number in [FILTER_DT_MIN_S, FILTER_DT_MAX_S]."""
    try:
        dt = float(state.dt_s)
    except (TypeError, ValueError):
        return False
    return FILTER_DT_MIN_S <= dt <= FILTER_DT_MAX_S


def all_admissible(state: FollowState, mass_range_kg: tuple[float, float], n_gears: int
                   ) -> bool:
    """Whether every row of `state` is admissible (plain floats for one-row states: the
    env's per-physics-step call, where this check costs a few microseconds)."""
    fields = (state.gap_m, state.v_host_mps, state.v_lead_mps, state.lead_accel_mps2,
              state.mass_kg, state.grade, state.gear)
    if all(np.size(x) == 1 for x in fields):
        try:
            gap, v_h, v_l, a_l, m, g, q = (float(np.asarray(x).reshape(-1)[0]) for x in fields)
        except (TypeError, ValueError):
            return False
        return bool(0.0 <= gap <= FILTER_GAP_MAX_M and 0.0 <= v_h <= FILTER_SPEED_MAX_MPS
                    and 0.0 <= v_l <= FILTER_SPEED_MAX_MPS and abs(a_l) <= FILTER_ACCEL_MAX_MPS2
                    and mass_range_kg[0] <= m <= mass_range_kg[1] and abs(g) <= GRADE_MAX
                    and 1.0 <= q <= n_gears and q.is_integer() and dt_admissible(state))
    return bool(field_checks(state, mass_range_kg, n_gears)[0].all())
