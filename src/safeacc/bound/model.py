"""The bound's stage model: fuel of one constant-acceleration transition in the best gear.

A DP stage moves the host from speed v to v + a dt_stage at constant acceleration a. The fuel
of that transition is summed over the env's own 0.1 s physics sub-steps exactly as
`TruckACCEnv` would burn it: at each sub-step the wheel torque that gives acceleration a at the
sub-step's speed (T = r_w (m_eq a + F_r), the truck model's own m_eq and F_r) and the fuel rate
`TruckModel.operating_point` gives for it. The gear is quasi-static: per agent period (0.5 s, where
the env takes its gear decisions) the valid gear (valid at every sub-step's speed, torque
within its limits at every sub-step) with the least fuel; no shift cost, no one-gear-per-step
limit (docs/bound.md measures what this costs).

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
                    grade: float, n_sub: int, dt_sim: float, gear_every: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Fuel [g] and best gears of constant-acceleration transitions (batch-first, any shape).

    The gear is chosen afresh every `gear_every` sub-steps (None: once for the whole
    transition), each the valid gear with the least fuel over its sub-steps. Returns
    (fuel_g with the input's shape, gears with one more axis, one per gear period); fuel is
    +inf (gears 0) where some period has no gear that realises the acceleration (torque
    beyond every valid gear's limits) or the speed would go negative."""
    v0, a = np.broadcast_arrays(np.asarray(v0, dtype=float), np.asarray(a, dtype=float))
    shape = v0.shape
    v0, a = v0.reshape(-1), a.reshape(-1)
    every = n_sub if gear_every is None else int(gear_every)
    if every < 1 or n_sub % every:
        raise ValueError(f"gear period of {every} sub-steps must divide {n_sub}")
    n_per = n_sub // every
    gears = np.arange(1, truck.p.n_gears + 1)
    vs = substep_speeds(v0, a, n_sub + 1, dt_sim)  # (m, s + 1): the end speed last
    v_end = vs[:, -1]
    # the env re-checks the gear at every sub-step: valid at each one's speed and the end's
    lo_s, hi_s = truck.valid_gear_range(np.maximum(vs, 0.0))
    lo_s = np.maximum(lo_s[:, :-1], lo_s[:, 1:]).reshape(-1, n_per, every).max(axis=-1)
    hi_s = np.minimum(hi_s[:, :-1], hi_s[:, 1:]).reshape(-1, n_per, every).min(axis=-1)
    v3 = vs[:, :-1, None]  # (m, s, g)
    g3 = gears[None, None, :]
    torque = truck.r_w * (truck.equivalent_mass(v3, g3, mass) * a[:, None, None]
                          + truck.resistance(v3, mass, grade))
    # standing still (v = 0, a <= 0): the plant's v >= 0 clamp holds the truck for any torque
    # up to the rolling resistance's, so it waits at T = 0 (idle fuel), not pushing against it
    held = (v3 <= 0.0) & (a[:, None, None] <= 0.0)
    torque = np.where(held, np.minimum(torque, 0.0), torque)
    t_min, t_max = truck.traction_limits(v3, g3, mass)
    tol = 1e-6 * (1.0 + np.abs(torque))
    fits = (torque >= t_min - tol) & (torque <= t_max + tol)
    ok = fits.reshape(-1, n_per, every, len(gears)).all(axis=2)  # (m, p, g)
    ok &= (g3 >= lo_s[:, :, None]) & (g3 <= hi_s[:, :, None])
    ok &= (v_end >= -1e-12)[:, None, None]
    fuel_rate = truck.operating_point(v3, g3, mass, torque).fuel_rate_g_s
    fuel = fuel_rate.reshape(-1, n_per, every, len(gears)).sum(axis=2) * dt_sim  # (m, p, g)
    # ties (fuel cut while braking: 0 g in several gears) go to the highest gear
    cost = np.where(ok, fuel - 1e-9 * g3, np.inf)
    k = np.argmin(cost, axis=2)  # (m, p)
    best = np.take_along_axis(fuel, k[:, :, None], axis=2)[:, :, 0]
    feasible = np.asarray(np.take_along_axis(ok, k[:, :, None], axis=2)[:, :, 0].all(axis=1))
    out_fuel = np.where(feasible, best.sum(axis=1), np.inf).reshape(shape)
    out_gear = np.where(feasible[:, None], gears[k], 0).reshape(*shape, n_per)
    return out_fuel, out_gear


def price_trajectory(truck: TruckModel, v: np.ndarray, period_s: float, mass: float,
                     grade: float, dt_sim: float = 0.1, gear_every: int | None = None
                     ) -> dict[str, float]:
    """Fuel of a speed trace (samples every `period_s`) under the bound's stage model:
    each period at the constant acceleration between its end speeds, in its best gear.

    The model's bias on a real run: price a controller's own trace and compare with the fuel
    the env reported. A period the model cannot realise (acceleration beyond every gear) is
    priced at the nearest acceleration it can, and counted in `unrealisable`."""
    v = np.asarray(v, dtype=float)
    n_sub = int(round(period_s / dt_sim))
    v0, v1 = v[:-1], v[1:]
    a = (v1 - v0) / period_s
    fuel, _ = transition_fuel(truck, v0, a, mass, grade, n_sub, dt_sim, gear_every)
    bad = ~np.isfinite(fuel)
    shrink = np.ones(bad.sum())
    idx = np.flatnonzero(bad)
    for _ in range(200):  # pull the acceleration towards 0 until a gear realises it
        if not idx.size:
            break
        shrink *= 0.97
        f, _ = transition_fuel(truck, v0[idx], a[idx] * shrink, mass, grade, n_sub, dt_sim,
                               gear_every)
        done = np.isfinite(f)
        fuel[idx[done]] = f[done]
        idx, shrink = idx[~done], shrink[~done]
    dist = stage_distance(v0, a, n_sub, dt_sim)
    fuel_g = float(fuel.sum())
    return {"fuel_g": fuel_g, "distance_m": float(dist.sum()),
            "mpg": float(truck.mpg(dist.sum(), fuel_g)), "unrealisable": int(bad.sum())}
