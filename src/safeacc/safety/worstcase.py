"""The certification's worst-case conditions (SPEC 5, eq. 11): the heaviest truck, the
steepest downhill, the host at its top speed, the lead at its hardest braking in the shipped
cycles, and the bounds on mu they imply. `safeacc.safety.certify` re-exports them."""

from __future__ import annotations

import numpy as np

from safeacc.constants import DT_SIM_S, Z0_M
from safeacc.cycles import SHIPPED, load_cycle
from safeacc.envs.scenarios import check_mass
from safeacc.safety.barriers import FollowState, mu
from safeacc.safety.certificate import WorstCase
from safeacc.truck import TruckModel


def max_lead_decel(cycles: tuple[str, ...] = SHIPPED) -> float:
    """Largest lead deceleration in the given cycles [m/s^2] (1 Hz segment slopes)."""
    worst = 0.0
    for name in cycles:
        c = load_cycle(name)
        worst = max(worst, float(-np.min(np.diff(c.speed_mps) / np.diff(c.time_s))))
    return worst


def top_speed(truck: TruckModel, mass: float, grade: float = 0.0) -> float:
    """Highest speed the truck reaches at full traction torque (flat road by default) [m/s]."""
    v = np.arange(0.0, 60.0, 0.01)
    gears = np.arange(1, truck.p.n_gears + 1)
    lo, hi = truck.valid_gear_range(v)
    valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
    _, t_max = truck.traction_limits(v[:, None], gears, mass)
    acc = np.where(valid, truck.acceleration(v[:, None], gears, mass, grade, t_max), -np.inf)
    stuck = np.nonzero(acc.max(axis=1) <= 0.0)[0]
    return float(v[stuck[0]]) if len(stuck) else float(v[-1])


def default_worst_case(truck: TruckModel | None = None, mass_kg: float | None = None,
                       grade: float = -0.05, v_max_mps: float | None = None,
                       lead_decel_mps2: float | None = None, z0_m: float = Z0_M,
                       dt_s: float = DT_SIM_S) -> WorstCase:
    """Defaults: heaviest preset mass, 5 % downhill, flat-road top speed at that mass, the
    largest lead deceleration in the six shipped cycles."""
    tm = truck or TruckModel()
    m = check_mass(tm.p, mass_kg) if mass_kg is not None else float(tm.p.mass_range_kg[1])
    v = float(v_max_mps) if v_max_mps is not None else top_speed(tm, m, 0.0)
    b = float(lead_decel_mps2) if lead_decel_mps2 is not None else max_lead_decel()
    return WorstCase(m, float(grade), v, b, float(z0_m), float(dt_s))


def mu_bounds(truck: TruckModel, wc: WorstCase) -> tuple[float, float]:
    """(mu_Tmax_xrm, mu_Tmin_xrm) of eq. (11) at the worst case, worst over the gears valid at
    v_max: the strongest acceleration and the weakest braking the plant can show."""
    v = wc.v_max_mps
    lo, hi = truck.valid_gear_range(v)
    gears = np.arange(int(lo), int(hi) + 1)
    t_min, t_max = truck.traction_limits(v, gears, wc.mass_kg)
    state = FollowState(0.0, v, 0.0, -wc.lead_decel_mps2, wc.mass_kg, wc.grade, gears, wc.dt_s)
    return float(np.min(mu(truck, state, t_max))), float(np.min(mu(truck, state, t_min)))
