"""Gain certification (SPEC 5): the paper's Algorithm 1 and a stronger plant-level worst case.

Algorithm 1 (paper section II) rolls out the virtual double integrator eta = [h, h'] under the
filter's boundary feedback mu = -k1 h - k2 h', saturated at the worst-case bounds of eq. (11)
(mu_Tmax_xrm <= mu <= mu_Tmin_xrm: host at top speed, heaviest truck, steepest downhill, lead at
its maximum deceleration) and held piecewise constant over dt, with the exact discretisation
eta(k+1) = e^{F dt} eta(k) + int_0^dt e^{F tau} G dtau mu(k).

The plant check simulates the real `TruckModel` with the filter at 0.1 s: heaviest truck,
steepest downhill, host at top speed proposing full traction torque (the worst explorer), each
gear request 1..10 held (the gearbox resolves it to a valid gear), the lead braking at its
maximum deceleration until it stops, then standing. Both run over a grid of initial
(gap, closing speed = v_h - v_l) and report where h = z - z0 stays >= 0.

Verdict: a barrier is certified when every grid point of its admissible initial set stays
safe. The admissible set is where the barrier's own guarantee starts: for the ECBF h0 >= 0 and
h0' + p h0 >= 0 (p the faster real root of s^2 + k2 s + k1), for the stopping barrier h_s0 >= 0.
With complex roots the ECBF guarantees nothing (its boundary dynamics oscillate: h dips below 0
from h0 > 0, h0' = 0 even unsaturated), and every start with h0 >= 0 is tested instead, a
stricter set: such gains certify only if all of those stay safe.

The worst-case conditions (`default_worst_case`, `top_speed`, `max_lead_decel`, `mu_bounds`)
live in `safeacc.safety.worstcase` and are re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from safeacc.constants import DT_SIM_S, K1, K2
from safeacc.errors import ConfigError
from safeacc.safety.barriers import BarrierFilter, ECBFFilter, FollowState, lead_step, make_filter
from safeacc.safety.certificate import (
    ALG1_SAMPLE_BUDGET,
    GRID_MAX_POINTS,
    H_TOL_M,
    HORIZON_MAX_S,
    PLANT_STEP_BUDGET,
    T_INF_MAX_S,
    Certificate,
    PlantTrace,
    PlantWorstTrace,
    Region,
    WorstCase,
    check_duration,
    check_work,
    grid_count,
)
from safeacc.safety.stopping import StoppingFilter
from safeacc.safety.worstcase import default_worst_case, mu_bounds
from safeacc.safety.worstcase import max_lead_decel as max_lead_decel  # re-exported
from safeacc.safety.worstcase import top_speed as top_speed  # re-exported
from safeacc.truck import TruckModel


# ---------------------------------------------------------------- Algorithm 1
def double_integrator_zoh(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{F dt}, int_0^dt e^{F tau} dtau G) for F = [[0, 1], [0, 0]], G = [0, 1]."""
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0  # F
    aug[1, 2] = 1.0  # G
    e = expm(aug * dt)
    return e[:2, :2], e[:2, 2]


@dataclass
class Alg1Result:
    """Rollouts of Algorithm 1 (arrays broadcast over gains and initial states, time last)."""

    t_s: np.ndarray
    h_m: np.ndarray
    h_dot_mps: np.ndarray
    mu_mps2: np.ndarray

    @property
    def min_h_m(self) -> np.ndarray:
        """Minimum of h over the rollout [m]."""
        return self.h_m.min(axis=-1)

    @property
    def h_final_m(self) -> np.ndarray:
        """h at t_inf (the paper's criterion: positive at infinity) [m]."""
        return self.h_m[..., -1]


def algorithm1(k1: Any, k2: Any, h0: Any, h_dot0: Any, mu_tmax_xrm: float,
               mu_tmin_xrm: float, dt: float = DT_SIM_S, t_inf: float = 60.0) -> Alg1Result:
    """The paper's Algorithm 1, batched: saturate mu, advance the exact ZOH step, mu = -K eta.

    mu starts at -K eta0 (mu_0); h and h' are recorded from t = 0 to t_inf."""
    if not mu_tmax_xrm <= mu_tmin_xrm:
        raise ConfigError(f"need mu_Tmax_xrm <= mu_Tmin_xrm, got {mu_tmax_xrm} > {mu_tmin_xrm}")
    if not (dt > 0 and t_inf >= dt):  # t_inf < dt simulated nothing and certified anything
        raise ConfigError(f"need dt > 0 and t_inf >= dt, got dt {dt:g} s, t_inf {t_inf:g} s")
    check_duration(t_inf, T_INF_MAX_S, "t_inf")
    k1, k2, h, hd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, k2, h0, h_dot0)))
    phi, gam = double_integrator_zoh(dt)
    n = int(math.ceil(t_inf / dt - 1e-9))
    check_work(float(h.size) * (n + 1), ALG1_SAMPLE_BUDGET, "Algorithm 1 samples (gains x "
               "grid points x time steps)", "a coarser grid, a longer dt or a shorter t_inf")
    hs, hds, mus = [h.copy()], [hd.copy()], []
    mu = -k1 * h - k2 * hd  # mu_0
    for _ in range(n):
        mu = np.clip(mu, mu_tmax_xrm, mu_tmin_xrm)  # the paper's if / elif saturation
        h, hd = (phi[0, 0] * h + phi[0, 1] * hd + gam[0] * mu,
                 phi[1, 0] * h + phi[1, 1] * hd + gam[1] * mu)
        mus.append(mu)
        hs.append(h)
        hds.append(hd)
        mu = -k1 * h - k2 * hd
    mus.append(np.clip(mu, mu_tmax_xrm, mu_tmin_xrm))
    return Alg1Result(np.arange(n + 1) * dt, np.stack(hs, -1), np.stack(hds, -1),
                      np.stack(mus, -1))


def ecbf_admissible(k1: Any, k2: Any, h0: Any, h_dot0: Any) -> np.ndarray:
    """Initial states the certificate tests: h0 >= 0 and h0' + p h0 >= 0 (p the faster real
    root of s^2 + k2 s + k1), where the ECBF guarantee starts. With complex roots it covers no
    start, and all of h0 >= 0 are tested (a stricter set, so such gains never pass by an
    empty one)."""
    k1, k2, h0, h_dot0 = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                               for x in (k1, k2, h0, h_dot0)))
    disc = k2**2 - 4.0 * k1
    real = disc >= 0
    p_fast = 0.5 * (k2 + np.sqrt(np.maximum(disc, 0.0)))
    cascade = ~real | (h_dot0 + p_fast * h0 >= -1e-12)
    return (h0 >= 0) & cascade


# ---------------------------------------------------------------- plant-level check
@dataclass
class PlantRollout:
    """Batched plant rollouts: min over time of h = z - z0 (per trajectory), optional traces."""

    min_h_m: np.ndarray
    t_s: np.ndarray | None = None
    h_m: np.ndarray | None = None  # (trajectory, time) when traced
    v_host_mps: np.ndarray | None = None
    v_lead_mps: np.ndarray | None = None
    infeasible_steps: np.ndarray | None = None

    def traces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, h_m, v_host_mps, v_lead_mps) of a rollout run with trace=True."""
        if self.t_s is None or self.h_m is None or self.v_host_mps is None \
                or self.v_lead_mps is None:
            raise ValueError("no traces: plant_rollout(..., trace=True) records them")
        return self.t_s, self.h_m, self.v_host_mps, self.v_lead_mps


def plant_steps(truck: TruckModel, wc: WorstCase, v_lead_max: float, horizon_s: float) -> int:
    """Physics steps of a plant rollout: until a lead from `v_lead_max` and the host (at its
    weakest braking) could have stopped, plus `horizon_s` (at most HORIZON_MAX_S)."""
    check_duration(horizon_s, HORIZON_MAX_S, "horizon")
    dec = StoppingFilter(truck).decel_at_tmin(np.linspace(0.0, wc.v_max_mps, 200), wc.mass_kg,
                                              wc.grade)
    b_min = max(float(dec.min()), 0.1)
    t_end = v_lead_max / wc.lead_decel_mps2 + wc.v_max_mps / b_min + horizon_s
    return int(math.ceil(t_end / wc.dt_s))


def plant_rollout(filt: BarrierFilter, wc: WorstCase, gap0: Any, closing0: Any, gear_req: Any,
                  horizon_s: float = 30.0, trace: bool = False) -> PlantRollout:
    """Simulate TruckModel + filter at wc.dt from host at v_max, lead at v_max - closing, the
    lead braking at wc.lead_decel until it stops; runs until the lead stops, the host could
    stop at its weakest braking, plus `horizon_s`. Inputs broadcast to one trajectory batch."""
    tm = filt.truck
    dt = wc.dt_s
    g0, c0, q = np.broadcast_arrays(np.asarray(gap0, dtype=float),
                                    np.asarray(closing0, dtype=float),
                                    np.asarray(gear_req, dtype=np.int64))
    shape = g0.shape
    g0, c0, q = g0.ravel(), c0.ravel(), q.ravel()
    m = np.full(g0.shape, wc.mass_kg)
    grade = np.full(g0.shape, wc.grade)
    v_h = np.full(g0.shape, wc.v_max_mps)
    v_l = np.maximum(wc.v_max_mps - c0, 0.0)
    z = g0.copy()
    b_l = wc.lead_decel_mps2
    n = plant_steps(tm, wc, float(v_l.max(initial=0.0)), horizon_s)
    check_work(float(g0.size) * n, PLANT_STEP_BUDGET, "plant steps (trajectories x physics "
               "steps)", "a coarser grid, fewer gear requests or a shorter horizon")
    min_h = z - wc.z0_m
    infeasible = np.zeros(g0.shape, dtype=np.int64)
    hs, vhs, vls = [z - wc.z0_m], [v_h.copy()], [v_l.copy()]
    for _ in range(n):
        gear, _ = tm.resolve_gear(v_h, q)
        moving = v_l > 0.0
        a_l = np.where(moving, -b_l, 0.0)
        state = FollowState(z, v_h, v_l, a_l, m, grade, gear, dt)
        _, t_max = tm.traction_limits(v_h, gear, m)
        res = filt(state, t_max)  # the worst explorer asks for full traction
        infeasible += ~res.feasible
        v_h1, dx, _ = tm.step(v_h, gear, m, grade, res.applied_nm, dt)
        v_l1, d_l = lead_step(v_l, a_l, dt)
        z = z + d_l - dx
        v_h, v_l = v_h1, v_l1
        min_h = np.minimum(min_h, z - wc.z0_m)
        if trace:
            hs.append(z - wc.z0_m)
            vhs.append(v_h.copy())
            vls.append(v_l.copy())
    out = PlantRollout(min_h.reshape(shape), infeasible_steps=infeasible.reshape(shape))
    if trace:
        out.t_s = np.arange(n + 1) * dt
        out.h_m = np.stack(hs, -1).reshape(shape + (n + 1,))
        out.v_host_mps = np.stack(vhs, -1).reshape(shape + (n + 1,))
        out.v_lead_mps = np.stack(vls, -1).reshape(shape + (n + 1,))
    return out


# ---------------------------------------------------------------- the certification
def check_budgets(truck: TruckModel, wc: WorstCase, grid_points: int, gears: int, gains: int,
                  horizon_s: float, t_inf_s: float | None) -> None:
    """Refuse (ConfigError) a certification whose grid, plant steps or Algorithm 1 samples
    exceed their caps, before anything is computed (`t_inf_s` None: no Algorithm 1)."""
    check_work(float(grid_points), GRID_MAX_POINTS, "grid points", "a coarser grid")
    n = plant_steps(truck, wc, wc.v_max_mps + 5.0, horizon_s)  # the grid's fastest lead
    check_work(float(grid_points) * gears * gains * n, PLANT_STEP_BUDGET, "plant steps "
               "(trajectories x physics steps)", "a coarser grid or a shorter horizon")
    if t_inf_s is not None:
        check_duration(t_inf_s, T_INF_MAX_S, "t_inf")
        steps = math.ceil(t_inf_s / wc.dt_s - 1e-9) + 1
        check_work(float(grid_points) * gains * steps, ALG1_SAMPLE_BUDGET, "Algorithm 1 "
                   "samples (gains x grid points x time steps)", "a coarser grid or a longer dt")


def default_grid(wc: WorstCase, gap_max_m: float = 200.0, gap_step_m: float = 2.5,
                 closing_step_mps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Initial gaps z0..gap_max and closing speeds -5..v_max (lead from v_max + 5 down to 0);
    at most GRID_MAX_POINTS, counted before they are made."""
    n_g = grid_count(wc.z0_m, gap_max_m, gap_step_m, "gap grid (z0..gap max, gap step)")
    n_c = grid_count(-5.0, wc.v_max_mps, closing_step_mps, "closing-speed grid (closing step)")
    check_work(float(n_g) * n_c, GRID_MAX_POINTS, f"grid of {n_g:.3g} gaps x {n_c:.3g} "
               "closing speeds", "a coarser gap or closing step, or a smaller gap max")
    gaps = np.arange(wc.z0_m, gap_max_m + 1e-9, gap_step_m)
    # anchored at 0, so that "zero closing speed" is a column of the grid whatever the step
    closing = np.concatenate([-np.arange(closing_step_mps, 5.0 + 1e-9, closing_step_mps)[::-1],
                              np.arange(0.0, wc.v_max_mps + 1e-9, closing_step_mps)])
    return gaps, closing


def certify(barrier: str = "ecbf", k1: float = K1, k2: float = K2,
            wc: WorstCase | None = None, truck: TruckModel | None = None,
            gaps_m: np.ndarray | None = None, closing_mps: np.ndarray | None = None,
            gears: tuple[int, ...] | None = None, horizon_s: float = 30.0,
            t_inf_s: float = 60.0, **barrier_kwargs: Any) -> Certificate:
    """Run Algorithm 1 (ECBF only) and the plant check over a grid of initial conditions."""
    tm = truck or TruckModel()
    wc = wc or default_worst_case(tm)
    g_def, c_def = default_grid(wc)
    gaps = np.asarray(g_def if gaps_m is None else gaps_m, dtype=float)
    closing = np.asarray(c_def if closing_mps is None else closing_mps, dtype=float)
    gears = tuple(range(1, tm.p.n_gears + 1)) if gears is None else tuple(gears)
    check_budgets(tm, wc, gaps.size * closing.size, len(gears), 1, horizon_s,
                  t_inf_s if barrier == "ecbf" else None)
    filt = make_filter(barrier, tm, wc.z0_m, k1, k2, **barrier_kwargs)
    mu_lo, mu_hi = mu_bounds(tm, wc)
    G, C = np.meshgrid(gaps, closing, indexing="ij")
    h0, hd0 = G - wc.z0_m, -C

    roll = plant_rollout(filt, wc, G[..., None], C[..., None], np.asarray(gears), horizon_s)
    min_h = roll.min_h_m.min(axis=-1)
    if isinstance(filt, ECBFFilter):
        adm = ecbf_admissible(k1, k2, h0, hd0)
    else:
        v_l0 = np.maximum(wc.v_max_mps - C, 0.0)
        s0 = FollowState(G, np.full_like(G, wc.v_max_mps), v_l0, 0.0, wc.mass_kg, wc.grade,
                         tm.p.n_gears, wc.dt_s)
        adm = (filt.barrier(s0) >= 0) if isinstance(filt, StoppingFilter) else h0 >= 0
    adm = adm & (wc.v_max_mps - C >= 0)  # the lead cannot drive backwards
    plant = Region(gaps, closing, min_h, min_h >= -H_TOL_M, adm)
    i, j = plant.worst()
    tr = plant_rollout(filt, wc, gaps[i], closing[j], np.asarray(gears), horizon_s, trace=True)
    worst_gear = int(np.argmin(tr.min_h_m))
    t_s, h_m, v_host, v_lead = tr.traces()
    plant_trace: PlantWorstTrace = {
        "initial": {"gap_m": float(gaps[i]), "closing_mps": float(closing[j]),
                    "gear_request": int(gears[worst_gear])},
        "t_s": np.round(t_s, 3).tolist(), "h_m": np.round(h_m[worst_gear], 4).tolist(),
        "v_host_mps": np.round(v_host[worst_gear], 4).tolist(),
        "v_lead_mps": np.round(v_lead[worst_gear], 4).tolist()}
    # for the plot: the smallest safe start at zero closing speed (the edge of the region)
    j0 = int(np.argmin(np.abs(closing)))
    g_safe = plant.min_safe_gap()[j0]
    safe_trace: PlantTrace | None = None
    if np.isfinite(g_safe):
        ts = plant_rollout(filt, wc, g_safe, closing[j0], np.asarray(gears), horizon_s,
                           trace=True)
        k = int(np.argmin(ts.min_h_m))
        ts_t, ts_h, _, _ = ts.traces()
        safe_trace = {"initial": {"gap_m": float(g_safe), "closing_mps": float(closing[j0]),
                                  "gear_request": int(gears[k])},
                      "t_s": np.round(ts_t, 3).tolist(), "h_m": np.round(ts_h[k], 4).tolist()}
    params = filt.settings()  # every setting, the defaults too (the assumed lead deceleration)
    cert = Certificate(barrier, params, wc, mu_lo, mu_hi, plant, plant_trace)
    cert.plant_safe_trace = safe_trace
    if barrier == "ecbf":
        a1 = algorithm1(k1, k2, h0, hd0, mu_lo, mu_hi, wc.dt_s, t_inf_s)
        a_min = a1.min_h_m
        reg = Region(gaps, closing, a_min, a_min >= -H_TOL_M, adm)
        ai, aj = reg.worst()
        cert.alg1 = reg
        cert.alg1_worst_trace = {
            "initial": {"gap_m": float(gaps[ai]), "closing_mps": float(closing[aj])},
            "t_s": np.round(a1.t_s, 3).tolist(), "h_m": np.round(a1.h_m[ai, aj], 4).tolist(),
            "h_final_m": float(a1.h_final_m[ai, aj])}
    return cert


# ---------------------------------------------------------------- gain search
def gain_search(k1s: Any, k2s: Any, wc: WorstCase | None = None,
                truck: TruckModel | None = None, gaps_m: np.ndarray | None = None,
                closing_mps: np.ndarray | None = None, gears: tuple[int, ...] = (1, 4, 7, 10),
                horizon_s: float = 30.0, t_inf_s: float = 60.0, **filter_kwargs: Any
                ) -> list[dict[str, Any]]:
    """Which (k1, k2) on a grid are certified (Algorithm 1 and plant) for the worst case, over
    the admissible part of a coarse grid of initial (gap, closing) and on its zero-closing
    column alone (steady following: host and lead at top speed, then the lead brakes, the
    paper's narrative); the plant runs every gain in one batch, behind an `ECBFFilter` with
    `filter_kwargs` (step_guard, margin_m)."""
    tm = truck or TruckModel()
    wc = wc or default_worst_case(tm)
    gaps = np.asarray(np.arange(wc.z0_m, 150.0 + 1e-9, 5.0) if gaps_m is None else gaps_m,
                      dtype=float)
    closing = np.asarray(np.arange(0.0, wc.v_max_mps + 1e-9, 4.0) if closing_mps is None
                         else closing_mps, dtype=float)
    check_budgets(tm, wc, gaps.size * closing.size, len(gears),
                  np.size(k1s) * np.size(k2s), horizon_s, t_inf_s)
    ECBFFilter(tm, wc.z0_m, np.asarray(k1s, dtype=float), np.asarray(k2s, dtype=float))  # gains
    K1, K2 = np.meshgrid(np.asarray(k1s, dtype=float), np.asarray(k2s, dtype=float),
                         indexing="ij")
    K1, K2 = K1.ravel(), K2.ravel()
    mu_lo, mu_hi = mu_bounds(tm, wc)
    G, C = np.meshgrid(gaps, closing, indexing="ij")
    h0, hd0 = G - wc.z0_m, -C
    kk1, kk2 = K1[:, None, None], K2[:, None, None]
    adm = ecbf_admissible(kk1, kk2, h0, hd0) & (wc.v_max_mps - C >= 0)
    a1 = algorithm1(kk1, kk2, h0, hd0, mu_lo, mu_hi, wc.dt_s, t_inf_s).min_h_m
    gq = np.asarray(gears)
    shape = (len(K1), len(gaps), len(closing), len(gq))
    k1b = np.broadcast_to(K1[:, None, None, None], shape).ravel()
    k2b = np.broadcast_to(K2[:, None, None, None], shape).ravel()
    filt = ECBFFilter(tm, wc.z0_m, k1b, k2b, **filter_kwargs)
    roll = plant_rollout(filt, wc, np.broadcast_to(G[None, :, :, None], shape).ravel(),
                         np.broadcast_to(C[None, :, :, None], shape).ravel(),
                         np.broadcast_to(gq, shape).ravel(), horizon_s)
    plant_min = roll.min_h_m.reshape(shape).min(axis=-1)
    j0 = int(np.argmin(np.abs(closing)))  # the steady-following column (closing ~ 0)
    rows = []
    for n in range(len(K1)):
        a = adm[n]
        p_min = float(np.min(np.where(a, plant_min[n], np.inf)))
        a_min = float(np.min(np.where(a, a1[n], np.inf)))
        p0 = float(np.min(np.where(a[:, j0], plant_min[n][:, j0], np.inf)))
        a0 = float(np.min(np.where(a[:, j0], a1[n][:, j0], np.inf)))
        reg = Region(gaps, closing, plant_min[n], plant_min[n] >= -H_TOL_M, a)
        rows.append({"k1": float(K1[n]), "k2": float(K2[n]),
                     "algorithm1_certified": bool(a_min >= -H_TOL_M),
                     "algorithm1_min_h_m": a_min,
                     "algorithm1_certified_zero_closing": bool(a0 >= -H_TOL_M),
                     "plant_certified": bool(p_min >= -H_TOL_M), "plant_min_h_m": p_min,
                     "plant_certified_zero_closing": bool(p0 >= -H_TOL_M),
                     "plant_min_h_m_zero_closing": p0,
                     "plant_safe_fraction": float(reg.safe[a].mean()) if a.any() else 0.0,
                     "min_safe_gap_m_at_zero_closing": _first(reg.min_safe_gap(), closing)})
    return rows


def _first(min_gap: np.ndarray, closing: np.ndarray) -> float | None:
    j = int(np.argmin(np.abs(closing)))
    return None if np.isnan(min_gap[j]) else float(min_gap[j])
