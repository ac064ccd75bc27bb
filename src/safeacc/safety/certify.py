"""Gain certification (SPEC 5): the paper's Algorithm 1 and a stronger plant-level worst case.

Algorithm 1 (`safeacc.safety.algorithm1`, re-exported here) rolls out the virtual double
integrator eta = [h, h'] under the filter's boundary feedback mu = -k1 h - k2 h', saturated at
eq. (11)'s bounds (mu_Tmax_xrm <= mu <= mu_Tmin_xrm: the strongest acceleration and the weakest
braking over the worst case) and held piecewise constant over dt; a start is safe when h >= 0
up to t_inf and the state has settled there (h >= 0 for ever after).

The plant check simulates the real `TruckModel` with the filter at 0.1 s: host proposing full
traction torque (the worst explorer), each gear request 1..10 held (the gearbox resolves it to
a valid gear), the lead braking at its maximum deceleration until it stops, then standing, on
the steepest downhill; from every initial (gap, closing speed = v_h - v_l) of a grid, at every
start speed and mass of the worst case (`WorstCase.start_speeds_mps`, `masses_kg`: the
envelope by default, the paper's heaviest truck at top speed with `paper=True`). It reports
where h = z - z0 stays >= 0.

Verdict: a barrier is certified when every admissible start stays safe. The admissible set is
where the barrier's own guarantee starts: for the ECBF h0 >= 0 and h0' + p h0 >= 0 (p the faster
real root of s^2 + k2 s + k1), for the stopping barrier h_s0 >= 0 (at the start's speed and
mass). With complex roots the ECBF guarantees nothing (its boundary dynamics oscillate: h dips
below 0 from h0 > 0, h0' = 0 even unsaturated), and every start with h0 >= 0 is tested instead,
a stricter set: such gains certify only if all of those stay safe.

The worst-case conditions (`default_worst_case`, `top_speed`, `max_lead_decel`, `mu_bounds`)
live in `safeacc.safety.worstcase` and are re-exported here.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from safeacc.constants import K1, K2
from safeacc.errors import ConfigError
from safeacc.safety.algorithm1 import (
    Alg1Result,
    algorithm1,
    double_integrator_zoh,
    ecbf_admissible,
    safe_for_all_time,
    settled,
)
from safeacc.safety.barriers import BarrierFilter, ECBFFilter, make_filter
from safeacc.safety.certificate import (
    ALG1_SAMPLE_BUDGET,
    GRID_MAX_POINTS,
    H_TOL_M,
    HORIZON_MAX_S,
    OFF_GRID_MAX,
    OFF_GRID_STARTS,
    PLANT_STEP_BUDGET,
    T_INF_MAX_S,
    Certificate,
    PlantTrace,
    PlantTraceStart,
    PlantWorstTrace,
    Region,
    WorstCase,
    check_duration,
    check_work,
    grid_count,
)
from safeacc.safety.plant import (
    PlantRollout,
    admissible,
    collapse,
    off_grid_check,
    plant_rollout,
    plant_starts,
    plant_steps,
    real_starts,
)
from safeacc.safety.worstcase import default_worst_case, mu_bounds
from safeacc.safety.worstcase import max_lead_decel as max_lead_decel  # re-exported
from safeacc.safety.worstcase import top_speed as top_speed  # re-exported
from safeacc.truck import TruckModel

__all__ = ["Alg1Result", "PlantRollout", "WorstCase", "algorithm1", "certify", "default_grid",
           "default_worst_case", "double_integrator_zoh", "ecbf_admissible", "gain_search",
           "max_lead_decel", "mu_bounds", "plant_rollout", "settled", "top_speed"]


# ---------------------------------------------------------------- the certification
def plant_work(truck: TruckModel, wc: WorstCase, gaps_n: int, closing: np.ndarray,
               gears: int, gains: int, horizon_s: float) -> float:
    """Plant steps (trajectories x physics steps) a certification over this grid needs."""
    real = real_starts(wc, closing)
    total = 0.0
    for s, v in enumerate(wc.start_speeds_mps):
        n = plant_steps(truck, wc, v + max(0.0, -float(np.min(closing))), horizon_s, v)
        total += float(gaps_n) * int(real[:, s].sum()) * len(wc.masses_kg) * gears * gains * n
    return total


def check_budgets(truck: TruckModel, wc: WorstCase, gaps_n: int, closing: np.ndarray,
                  gears: int, gains: int, horizon_s: float, t_inf_s: float | None,
                  off_grid: int = 0) -> None:
    """Refuse (ConfigError) a certification whose grid, plant steps or Algorithm 1 samples
    exceed their caps, before anything is computed (`t_inf_s` None: no Algorithm 1)."""
    grid_points = gaps_n * len(closing)
    check_work(float(grid_points), GRID_MAX_POINTS, "grid points", "a coarser grid")
    check_duration(horizon_s, HORIZON_MAX_S, "horizon")
    v_top = wc.v_max_mps + max(0.0, -float(np.min(closing)))
    work = plant_work(truck, wc, gaps_n, closing, gears, gains, horizon_s)
    work += off_grid * plant_steps(truck, wc, v_top, horizon_s, wc.v_max_mps)
    check_work(work, PLANT_STEP_BUDGET, "plant steps (trajectories x physics steps)",
               "a coarser grid, a larger start-speed step, fewer off-grid starts or a "
               "shorter horizon")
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


def _admissible_starts(filt: BarrierFilter, wc: WorstCase, gaps: np.ndarray,
                       closing: np.ndarray) -> np.ndarray:
    """(gap, closing, start speed, mass): real starts where the barrier's guarantee starts."""
    G, C, V, M = np.meshgrid(gaps, closing, np.asarray(wc.start_speeds_mps),
                             np.asarray(wc.masses_kg), indexing="ij")
    return admissible(filt, wc, G, C, V, M)


def _trace(filt: BarrierFilter, wc: WorstCase, gap: float, closing: float, s: int, k: int,
           gears: tuple[int, ...], gear_index: int, horizon_s: float
           ) -> tuple[PlantRollout, PlantTraceStart]:
    """One traced plant rollout from a start (start speed index s, mass index k, the gear
    request's index; -1, no request recorded, takes the first) and its `initial` record."""
    v0, m0 = wc.start_speeds_mps[s], wc.masses_kg[k]
    q = gears[max(gear_index, 0)]
    tr = plant_rollout(filt, wc, gap, closing, q, horizon_s, trace=True, v_host0=v0,
                       mass_kg=m0)
    return tr, {"gap_m": gap, "closing_mps": closing, "gear_request": int(q),
                "v_host_mps": round(v0, 6), "mass_kg": m0}


def _per_start(min_h: np.ndarray, adm: np.ndarray, wc: WorstCase, gaps: np.ndarray,
               closing: np.ndarray) -> list[dict[str, Any]]:
    """Per (start speed, mass): min h over its admissible starts, the safe fraction and the
    smallest safe gap at zero closing speed: where in the envelope the barrier fails."""
    j0 = int(np.argmin(np.abs(closing)))
    out = []
    for s, v in enumerate(wc.start_speeds_mps):
        for k, m in enumerate(wc.masses_kg):
            a, mh = adm[:, :, s, k], min_h[:, :, s, k]
            # a lead that would start below 0 m/s is no start: nothing unsafe there
            reg = Region(gaps, closing, np.nan_to_num(mh, nan=np.inf), ~(mh < -H_TOL_M), a)
            g0 = reg.min_safe_gap()[j0]
            out.append({"v_host_mps": round(v, 6), "mass_kg": m,
                        "min_h_m": float(np.min(np.where(a, mh, np.inf))) if a.any() else None,
                        "safe_fraction": float(reg.safe[a].mean()) if a.any() else None,
                        "min_safe_gap_m_at_zero_closing": None if np.isnan(g0) else float(g0)})
    return out


def certify(barrier: str = "ecbf", k1: float = K1, k2: float = K2,
            wc: WorstCase | None = None, truck: TruckModel | None = None,
            gaps_m: np.ndarray | None = None, closing_mps: np.ndarray | None = None,
            gears: tuple[int, ...] | None = None, horizon_s: float = 30.0,
            t_inf_s: float = 60.0, off_grid: int = OFF_GRID_STARTS, seed: int = 0,
            **barrier_kwargs: Any) -> Certificate:
    """Run Algorithm 1 (ECBF only) and the plant check over a grid of initial conditions,
    then the plant check from `off_grid` random admissible starts between the grid's points
    (drawn with `seed`; 0: none), which must stay safe too."""
    tm = truck or TruckModel()
    wc = wc or default_worst_case(tm)
    g_def, c_def = default_grid(wc)
    gaps = np.asarray(g_def if gaps_m is None else gaps_m, dtype=float)
    closing = np.asarray(c_def if closing_mps is None else closing_mps, dtype=float)
    gears = tuple(range(1, tm.p.n_gears + 1)) if gears is None else tuple(gears)
    for what, x, top in (("off-grid starts", off_grid, OFF_GRID_MAX),
                         ("the off-grid seed", seed, 2**63 - 1)):
        if isinstance(x, bool) or not isinstance(x, numbers.Integral) or not 0 <= x <= top:
            raise ConfigError(f"{what} must be an integer in [0, {top}], got {x!r}")
    off_grid, seed = int(off_grid), int(seed)
    check_budgets(tm, wc, gaps.size, closing, len(gears), 1, horizon_s,
                  t_inf_s if barrier == "ecbf" else None, off_grid)
    filt = make_filter(barrier, tm, wc.z0_m, k1, k2, **barrier_kwargs)
    mu_lo, mu_hi = mu_bounds(tm, wc)
    G, C = np.meshgrid(gaps, closing, indexing="ij")
    h0, hd0 = G - wc.z0_m, -C

    starts, worst_gear = plant_starts(lambda shape: filt, wc, gaps, closing, gears, horizon_s)
    adm4 = _admissible_starts(filt, wc, gaps, closing)
    min_h, adm = collapse(starts, adm4)
    plant = Region(gaps, closing, min_h, min_h >= -H_TOL_M, adm)
    # the worst admissible start; with none admissible, the worst real one (never a lead
    # starting below 0 m/s: those are NaN)
    pick = adm4 if adm4.any() else ~np.isnan(starts)
    i, j, s, k = np.unravel_index(int(np.argmin(np.where(pick, starts, np.inf))), starts.shape)
    tr, initial = _trace(filt, wc, float(gaps[i]), float(closing[j]), int(s), int(k), gears,
                         int(worst_gear[i, j, s, k]), horizon_s)
    t_s, h_m, v_host, v_lead = tr.traces()
    plant_trace: PlantWorstTrace = {
        "initial": initial, "t_s": np.round(t_s, 3).tolist(), "h_m": np.round(h_m, 4).tolist(),
        "v_host_mps": np.round(v_host, 4).tolist(), "v_lead_mps": np.round(v_lead, 4).tolist()}
    # for the plot: the smallest safe start at zero closing speed (the edge of the region),
    # from the start speed and mass with the lowest min h there (admissible ones if any)
    j0 = int(np.argmin(np.abs(closing)))
    g_safe = plant.min_safe_gap()[j0]
    safe_trace: PlantTrace | None = None
    if np.isfinite(g_safe):
        ig = int(np.argmin(np.abs(gaps - g_safe)))
        a0 = adm4[ig, j0] if adm4[ig, j0].any() else ~np.isnan(starts[ig, j0])
        row = np.where(a0, starts[ig, j0], np.inf)
        s, k = np.unravel_index(int(np.argmin(row)), row.shape)
        ts, initial = _trace(filt, wc, float(g_safe), float(closing[j0]), int(s), int(k), gears,
                             int(worst_gear[ig, j0, s, k]), horizon_s)
        ts_t, ts_h, _, _ = ts.traces()
        safe_trace = {"initial": initial, "t_s": np.round(ts_t, 3).tolist(),
                      "h_m": np.round(ts_h, 4).tolist()}
    params = filt.settings()  # every setting, the defaults too (the assumed lead deceleration)
    cert = Certificate(barrier, params, wc, mu_lo, mu_hi, plant, plant_trace)
    cert.plant_safe_trace = safe_trace
    cert.plant_per_start = _per_start(starts, adm4, wc, gaps, closing)
    if off_grid:
        cert.off_grid = off_grid_check(filt, wc, off_grid, float(gaps.max()), float(closing.min()),
                                  gears, horizon_s, seed)
    if barrier == "ecbf":
        a1 = algorithm1(k1, k2, h0, hd0, mu_lo, mu_hi, wc.dt_s, t_inf_s)
        a_min = a1.min_h_m
        a_safe, done = safe_for_all_time(a1, k1, k2, mu_lo, mu_hi, wc.dt_s, H_TOL_M)
        a_adm = adm  # the ECBF's cone, where a start with a real lead exists (v_max is one)
        reg = Region(gaps, closing, a_min, a_safe, a_adm)
        failed = a_adm & ~reg.safe  # show a start that fails (or is undecided) if there is one
        ai, aj = (np.unravel_index(int(np.argmin(np.where(failed, a_min, np.inf))), a_min.shape)
                  if failed.any() else reg.worst())
        cert.alg1 = reg
        cert.alg1_undecided = int(np.sum(a_adm & (a_min >= -H_TOL_M) & ~done))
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
    column alone (steady following: host and lead at equal speed, then the lead brakes, the
    paper's narrative); the plant runs every gain in one batch per start speed, behind an
    `ECBFFilter` with `filter_kwargs` (step_guard, margin_m)."""
    tm = truck or TruckModel()
    wc = wc or default_worst_case(tm)
    gaps = np.asarray(np.arange(wc.z0_m, 150.0 + 1e-9, 5.0) if gaps_m is None else gaps_m,
                      dtype=float)
    closing = np.asarray(np.arange(0.0, wc.v_max_mps + 1e-9, 4.0) if closing_mps is None
                         else closing_mps, dtype=float)
    check_budgets(tm, wc, gaps.size, closing, len(gears), np.size(k1s) * np.size(k2s),
                  horizon_s, t_inf_s)
    ECBFFilter(tm, wc.z0_m, np.asarray(k1s, dtype=float), np.asarray(k2s, dtype=float))  # gains
    K1, K2 = np.meshgrid(np.asarray(k1s, dtype=float), np.asarray(k2s, dtype=float),
                         indexing="ij")
    K1, K2 = K1.ravel(), K2.ravel()
    mu_lo, mu_hi = mu_bounds(tm, wc)
    G, C = np.meshgrid(gaps, closing, indexing="ij")
    h0, hd0 = G - wc.z0_m, -C
    kk1, kk2 = K1[:, None, None], K2[:, None, None]
    adm = ecbf_admissible(kk1, kk2, h0, hd0) & (wc.v_max_mps - C >= 0)
    a1 = algorithm1(kk1, kk2, h0, hd0, mu_lo, mu_hi, wc.dt_s, t_inf_s)
    a_safe, _ = safe_for_all_time(a1, kk1, kk2, mu_lo, mu_hi, wc.dt_s, H_TOL_M)
    a1_min = a1.min_h_m

    def gains_for(shape: tuple[int, ...]) -> ECBFFilter:
        pad = (slice(None),) + (None,) * (len(shape) - 1)
        return ECBFFilter(tm, wc.z0_m, np.broadcast_to(K1[pad], shape).ravel(),
                          np.broadcast_to(K2[pad], shape).ravel(), **filter_kwargs)

    starts, _ = plant_starts(gains_for, wc, gaps, closing, gears, horizon_s, lead=(len(K1),))
    real = real_starts(wc, closing)[None, None, :, :, None]
    plant_min, _ = collapse(starts, np.broadcast_to(adm[..., None, None] & real, starts.shape))
    j0 = int(np.argmin(np.abs(closing)))  # the steady-following column (closing ~ 0)
    rows = []
    for n in range(len(K1)):
        a = adm[n]
        p_min = float(np.min(np.where(a, plant_min[n], np.inf)))
        a_min = float(np.min(np.where(a, a1_min[n], np.inf)))
        p0 = float(np.min(np.where(a[:, j0], plant_min[n][:, j0], np.inf)))
        a0 = float(np.min(np.where(a[:, j0], a1_min[n][:, j0], np.inf)))
        reg = Region(gaps, closing, plant_min[n], plant_min[n] >= -H_TOL_M, a)
        rows.append({"k1": float(K1[n]), "k2": float(K2[n]),
                     "algorithm1_certified": bool(a.any() and np.all(a_safe[n][a])),
                     "algorithm1_min_h_m": a_min,
                     "algorithm1_certified_zero_closing": bool(
                         a[:, j0].any() and np.all(a_safe[n][:, j0][a[:, j0]])),
                     "algorithm1_min_h_m_zero_closing": a0,
                     "plant_certified": bool(p_min >= -H_TOL_M), "plant_min_h_m": p_min,
                     "plant_certified_zero_closing": bool(p0 >= -H_TOL_M),
                     "plant_min_h_m_zero_closing": p0,
                     "plant_safe_fraction": float(reg.safe[a].mean()) if a.any() else 0.0,
                     "min_safe_gap_m_at_zero_closing": _first(reg.min_safe_gap(), closing)})
    return rows


def _first(min_gap: np.ndarray, closing: np.ndarray) -> float | None:
    j = int(np.argmin(np.abs(closing)))
    return None if np.isnan(min_gap[j]) else float(min_gap[j])
