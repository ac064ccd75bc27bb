"""The certification's worst-case conditions (SPEC 5, eq. 11) and the bounds on mu they imply.

The paper's worst case is one point: the heaviest truck at its top speed on the steepest
downhill, the lead at its hardest braking in the shipped cycles. It is not the worst over the
envelope (a review, 2026-12-24): braking is weakest at low speed in gear 1, where a lighter
truck brakes worse, and downhill the truck exceeds its flat-road top speed. So the default
worst case is an envelope: eq. (11)'s bounds are the worst over every host speed in
[0, v_max] and both ends of the mass range, v_max is the top speed on the downhill, and the
plant check starts at host speeds 0, 1, ..., 14 m/s, every 5 m/s from 15 and v_max at both
masses (`WorstCase.start_speeds_mps`). `paper=True` gives
the paper's point. `safeacc.safety.certify` re-exports these."""

from __future__ import annotations

import numpy as np

from safeacc.constants import DT_SIM_S, Z0_M
from safeacc.cycles import SHIPPED, load_cycle
from safeacc.envs.scenarios import check_mass
from safeacc.safety.barriers import FollowState, mu
from safeacc.safety.certificate import SPEED_STEP_MPS, WorstCase
from safeacc.safety.stopping import sample_speeds
from safeacc.truck import TruckModel

MU_SPEED_STEP_MPS = 0.05  # eq. (11) over speeds: this grid plus every gear or clutch edge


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
                       dt_s: float = DT_SIM_S, paper: bool = False,
                       speed_step_mps: float = SPEED_STEP_MPS) -> WorstCase:
    """The envelope (default): the preset's mass range (or `mass_kg` alone), host start speeds
    every 1 m/s below 15 m/s, every `speed_step_mps` from there and v_max = the highest top
    speed over those masses on `grade`
    (a downhill: faster than on the flat). `paper=True`: the paper's point, the heaviest mass
    (or `mass_kg`) at its flat-road top speed. Either way the lead brakes as hard as the
    hardest of the six shipped cycles unless `lead_decel_mps2` says otherwise."""
    tm = truck or TruckModel()
    lo, hi = (float(x) for x in tm.p.mass_range_kg)
    if mass_kg is not None:
        lo = hi = check_mass(tm.p, mass_kg)
    b = float(lead_decel_mps2) if lead_decel_mps2 is not None else max_lead_decel()
    if paper:
        v = float(v_max_mps) if v_max_mps is not None else top_speed(tm, hi, 0.0)
        return WorstCase(hi, float(grade), v, b, float(z0_m), float(dt_s))
    v = (float(v_max_mps) if v_max_mps is not None
         else max(top_speed(tm, m, min(float(grade), 0.0)) for m in {lo, hi}))
    return WorstCase(hi, float(grade), v, b, float(z0_m), float(dt_s),
                     mass_min_kg=lo if lo < hi else None, speed_step_mps=float(speed_step_mps))


def mu_bounds(truck: TruckModel, wc: WorstCase) -> tuple[float, float]:
    """(mu_Tmax_xrm, mu_Tmin_xrm) of eq. (11): the strongest acceleration and the weakest
    braking the plant can show, worst over the gears valid at each speed; at v_max and the
    worst case's mass (the paper's point) or, for an envelope, over every speed in [0, v_max]
    (a fine grid plus every speed where the valid gears or the clutch change) and both
    masses (the acceleration at a fixed torque is monotone in mass)."""
    if wc.envelope:
        v = sample_speeds(truck, np.append(np.arange(0.0, wc.v_max_mps, MU_SPEED_STEP_MPS),
                                           wc.v_max_mps))
    else:
        v = np.array([wc.v_max_mps])
    gears = np.arange(1, truck.p.n_gears + 1)
    lo, hi = truck.valid_gear_range(v)
    valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
    worst_acc, worst_brake = np.inf, np.inf
    for m in wc.masses_kg:
        vv = v[:, None]
        t_min, t_max = truck.traction_limits(vv, gears, m)
        state = FollowState(0.0, vv, 0.0, -wc.lead_decel_mps2, m, wc.grade, gears, wc.dt_s)
        worst_acc = min(worst_acc, float(np.min(np.where(valid, mu(truck, state, t_max),
                                                         np.inf))))
        worst_brake = min(worst_brake, float(np.min(np.where(valid, mu(truck, state, t_min),
                                                             np.inf))))
    return worst_acc, worst_brake
