"""The bound's stage model: fuel of one constant-acceleration transition in the best gear.

A DP stage moves the host from speed v to v + a dt_stage at constant acceleration a. The fuel
of that transition is summed over the env's own 0.1 s physics sub-steps exactly as
`TruckACCEnv` would burn it: at each sub-step the wheel torque that gives acceleration a at the
sub-step's speed (T = r_w (m_eq a + F_r), the truck model's own m_eq and F_r) and the fuel rate
`TruckModel.operating_point` gives for it. The gear is quasi-static: per transition, the valid
gear (valid at both end speeds, torque within its limits at every sub-step) with the least
fuel; no shift cost, no one-gear-per-step limit (docs/bound.md measures what this costs).

Distances use the env's semi-implicit Euler (x += v' dt after v' = v + a dt), so the stage's
kinematics equal the plant's, not just the continuous-time integral.
"""

from __future__ import annotations

import numpy as np

from safeacc.truck import TruckModel


def substep_speeds(v0: np.ndarray, a: np.ndarray, n_sub: int, dt_sim: float) -> np.ndarray:
    """Speeds at the start of each physics sub-step of a constant-acceleration stage."""
    s = np.arange(n_sub)
    return np.asarray(v0, dtype=float)[..., None] + np.asarray(a, dtype=float)[..., None] \
        * (s * dt_sim)


def stage_distance(v0: np.ndarray, a: np.ndarray, n_sub: int, dt_sim: float) -> np.ndarray:
    """Distance of a constant-acceleration stage under the env's integrator:
    sum_s (v0 + a (s + 1) dt) dt = v0 T + a T (T + dt) / 2 with T = n_sub dt."""
    t = n_sub * dt_sim
    return np.asarray(v0, dtype=float) * t + np.asarray(a, dtype=float) * t * (t + dt_sim) / 2.0


def transition_fuel(truck: TruckModel, v0: np.ndarray, a: np.ndarray, mass: float,
                    grade: float, n_sub: int, dt_sim: float) -> tuple[np.ndarray, np.ndarray]:
    """Fuel [g] and best gear of constant-acceleration transitions (batch-first, any shape).

    Returns (fuel_g, gear); fuel is +inf (gear 0) where no gear can realise the acceleration
    (torque beyond every valid gear's limits, or a speed that would go negative)."""
    v0, a = np.broadcast_arrays(np.asarray(v0, dtype=float), np.asarray(a, dtype=float))
    shape = v0.shape
    v0, a = v0.reshape(-1), a.reshape(-1)
    n_g = truck.p.n_gears
    gears = np.arange(1, n_g + 1)
    vs = substep_speeds(v0, a, n_sub, dt_sim)  # (m, s)
    v_end = v0 + a * n_sub * dt_sim
    lo0, hi0 = truck.valid_gear_range(v0)
    lo1, hi1 = truck.valid_gear_range(np.maximum(v_end, 0.0))
    lo_s, hi_s = truck.valid_gear_range(vs)  # (m, s): the env re-checks the gear every sub-step
    lo = np.maximum(np.maximum(lo0, lo1), lo_s.max(axis=-1))
    hi = np.minimum(np.minimum(hi0, hi1), hi_s.min(axis=-1))
    v3 = vs[:, :, None]  # (m, s, g)
    g3 = gears[None, None, :]
    torque = truck.r_w * (truck.equivalent_mass(v3, g3, mass) * a[:, None, None]
                          + truck.resistance(v3, mass, grade))
    t_min, t_max = truck.traction_limits(v3, g3, mass)
    tol = 1e-6 * (1.0 + np.abs(torque))
    ok = np.all((torque >= t_min - tol) & (torque <= t_max + tol), axis=1)  # (m, g)
    ok &= (gears[None, :] >= lo[:, None]) & (gears[None, :] <= hi[:, None])
    ok &= (v_end >= -1e-12)[:, None]
    fuel_rate = truck.operating_point(v3, g3, mass, torque).fuel_rate_g_s
    fuel = fuel_rate.sum(axis=1) * dt_sim  # (m, g)
    # ties (fuel cut while braking: 0 g in several gears) go to the highest gear
    cost = np.where(ok, fuel - 1e-9 * gears[None, :], np.inf)
    k = np.argmin(cost, axis=1)
    best = fuel[np.arange(len(k)), k]
    feasible = ok[np.arange(len(k)), k]
    out_fuel = np.where(feasible, best, np.inf).reshape(shape)
    out_gear = np.where(feasible, gears[k], 0).reshape(shape)
    return out_fuel, out_gear


def price_trajectory(truck: TruckModel, v: np.ndarray, period_s: float, mass: float,
                     grade: float, dt_sim: float = 0.1) -> dict[str, float]:
    """Fuel of a speed trace (samples every `period_s`) under the bound's stage model:
    each period at the constant acceleration between its end speeds, in its best gear.

    The model's bias on a real run: price a controller's own trace and compare with the fuel
    the env reported. A period the model cannot realise (acceleration beyond every gear) is
    priced at the nearest acceleration it can, and counted in `unrealisable`."""
    v = np.asarray(v, dtype=float)
    n_sub = int(round(period_s / dt_sim))
    v0, v1 = v[:-1], v[1:]
    a = (v1 - v0) / period_s
    fuel, _ = transition_fuel(truck, v0, a, mass, grade, n_sub, dt_sim)
    bad = ~np.isfinite(fuel)
    shrink = np.ones(bad.sum())
    idx = np.flatnonzero(bad)
    for _ in range(200):  # pull the acceleration towards 0 until a gear realises it
        if not idx.size:
            break
        shrink *= 0.97
        f, _ = transition_fuel(truck, v0[idx], a[idx] * shrink, mass, grade, n_sub, dt_sim)
        done = np.isfinite(f)
        fuel[idx[done]] = f[done]
        idx, shrink = idx[~done], shrink[~done]
    dist = stage_distance(v0, a, n_sub, dt_sim)
    fuel_g = float(fuel.sum())
    return {"fuel_g": fuel_g, "distance_m": float(dist.sum()),
            "mpg": float(truck.mpg(dist.sum(), fuel_g)), "unrealisable": int(bad.sum())}
