"""An economy gearbox (batched): the gear change that serves a wheel torque on least fuel.

The rules are the PID's (docs/pid.md: `PIDGains.shift_penalty`, `min_dwell_s`), applied to
the wheel torque a controller asks in the gear in force rather than to a demanded
acceleration: among the valid gears that can deliver the torque, the one that burns least;
one gear per agent step towards it; a shift only if it saves `shift_penalty` of the fuel
rate; none back against the last shift within `min_dwell_s`; none for a braking torque; a
full-traction request that a lower gear could serve better kicks down. `ACCBatch(shift=
"economy")` shifts by it (docs/physics.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safeacc.truck import TruckModel


@dataclass(frozen=True)
class ShiftRules:
    """The economy gearbox's thresholds (the PID's defaults)."""

    shift_penalty: float = 0.03  # a shift must save this fraction of the fuel rate
    min_dwell_s: float = 3.0  # time before shifting back against the last shift


def economy_shift(truck: TruckModel, v: np.ndarray, gear: np.ndarray, mass: np.ndarray,
                  torque: np.ndarray, since_shift_s: np.ndarray, last_shift: np.ndarray,
                  kickdown: np.ndarray, rules: ShiftRules = ShiftRules()) -> np.ndarray:
    """Gear change (-1, 0, +1) per row for the wheel torque [N m] asked in the current gear.

    `since_shift_s` and `last_shift` (-1, 0, +1) are the time since and direction of each
    row's last shift; `kickdown` marks full-traction requests."""
    gears = np.arange(1, truck.p.n_gears + 1)
    lo, hi = truck.valid_gear_range(v)
    valid = (gears[None] >= lo[:, None]) & (gears[None] <= hi[:, None])  # [n, G]
    v2, m2, want = v[:, None], mass[:, None], torque[:, None]
    t_min, t_max = truck.traction_limits(v2, gears[None], m2)
    fuel = truck.operating_point(v2, gears[None], m2, want).fuel_rate_g_s
    feasible = valid & (want <= t_max + 1e-6) & (want >= t_min - 1e-6)
    cost = np.where(feasible, fuel, np.inf)
    best = np.argmin(cost, axis=1) + 1
    strongest = np.argmax(np.where(valid, t_max, -np.inf), axis=1) + 1
    rows = np.arange(len(v))
    here = gear - 1
    kick = kickdown & (t_max[rows, strongest - 1] > t_max[rows, here] * 1.001)
    target = np.where(feasible.any(axis=1), best, strongest)
    reverse = np.sign(target - gear) == -last_shift
    settled = (since_shift_s >= rules.min_dwell_s) | ~reverse
    worth = cost[rows, target - 1] < cost[rows, here] * (1.0 - rules.shift_penalty)
    keep = feasible[rows, here] & (~settled | ~worth | (torque < 0))
    target = np.where(kick, strongest, np.where(keep, gear, target))
    return np.sign(target - gear).astype(np.int64)
