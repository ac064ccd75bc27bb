"""The plant-level check's simulation (SPEC 5): `TruckModel` and a barrier filter at the
physics step, batched over initial (gap, closing speed), start speed, mass and gear request,
the host proposing full traction (the worst explorer), the lead braking at the worst case's
deceleration until it stops; the admissible starts and the random off-grid ones.
`safeacc.safety.certify` turns these into a verdict."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.safety.algorithm1 import ecbf_admissible, ecbf_fast_root
from safeacc.safety.barriers import BarrierFilter, ECBFFilter, FollowState, lead_step
from safeacc.safety.certificate import (
    H_TOL_M,
    HORIZON_MAX_S,
    OFF_GRID_ROUND_MAX,
    OFF_GRID_ROUNDS,
    PLANT_STEP_BUDGET,
    OffGrid,
    WorstCase,
    check_duration,
    check_work,
)
from safeacc.safety.stopping import StoppingFilter, decel_at_tmin
from safeacc.truck import TruckModel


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


def plant_steps(truck: TruckModel, wc: WorstCase, v_lead_max: float, horizon_s: float,
                v_host_max: float | None = None, masses_kg: Any = None) -> int:
    """Physics steps of a plant rollout: until a lead from `v_lead_max` and the host from
    max(v_max, `v_host_max`) could have stopped (at its weakest braking over `masses_kg`,
    default the worst case's: a host starting slower may speed up to v_max first), plus
    `horizon_s` (at most HORIZON_MAX_S)."""
    check_duration(horizon_s, HORIZON_MAX_S, "horizon")
    v_h = max(wc.v_max_mps, 0.0 if v_host_max is None else float(v_host_max))
    ms = wc.masses_kg if masses_kg is None else np.unique(np.asarray(masses_kg, dtype=float))
    speeds = np.linspace(0.0, max(v_h, 0.1), 200)
    b_min = max(min(float(decel_at_tmin(truck, speeds, m, wc.grade).min()) for m in ms), 0.1)
    t_end = v_lead_max / wc.lead_decel_mps2 + v_h / b_min + horizon_s
    return int(math.ceil(t_end / wc.dt_s))


def plant_rollout(filt: BarrierFilter, wc: WorstCase, gap0: Any, closing0: Any, gear_req: Any,
                  horizon_s: float = 30.0, trace: bool = False, v_host0: Any = None,
                  mass_kg: Any = None) -> PlantRollout:
    """Simulate TruckModel + filter at wc.dt from the host at `v_host0` (default v_max) and
    `mass_kg` (default the worst case's), the lead at v_host0 - closing braking at
    wc.lead_decel until it stops; runs until the lead stops, the host could stop at its
    weakest braking, plus `horizon_s`. Inputs broadcast to one trajectory batch."""
    tm = filt.truck
    dt = wc.dt_s
    v0 = wc.v_max_mps if v_host0 is None else v_host0
    m0 = wc.mass_kg if mass_kg is None else mass_kg
    g0, c0, q, v_h, m = np.broadcast_arrays(
        np.asarray(gap0, dtype=float), np.asarray(closing0, dtype=float),
        np.asarray(gear_req, dtype=np.int64), np.asarray(v0, dtype=float),
        np.asarray(m0, dtype=float))
    shape = g0.shape
    g0, c0, q, v_h, m = (x.ravel().copy() for x in (g0, c0, q, v_h, m))
    grade = np.full(g0.shape, wc.grade)
    v_l = np.maximum(v_h - c0, 0.0)
    z = g0.copy()
    b_l = wc.lead_decel_mps2
    # the weakest braking is at an end of the mass range (monotone in mass): the ends suffice
    n = plant_steps(tm, wc, float(v_l.max(initial=0.0)), horizon_s,
                    float(v_h.max(initial=0.0)), (m.min(), m.max()) if m.size else None)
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


def real_starts(wc: WorstCase, closing: np.ndarray) -> np.ndarray:
    """(closing, start speed): whether the lead's start speed v_host - closing is >= 0."""
    v = np.asarray(wc.start_speeds_mps)
    return np.asarray(closing, dtype=float)[:, None] <= v[None, :] + 1e-9


def plant_starts(make_filter_for: Callable[[tuple[int, ...]], BarrierFilter], wc: WorstCase,
                 gaps: np.ndarray, closing: np.ndarray, gears: tuple[int, ...],
                 horizon_s: float, lead: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Min h over the gear requests for every start (*lead, gap, closing, start speed, mass)
    and the worst request's index; NaN (and -1) where the lead would start below 0 m/s. One
    batch per start speed; `make_filter_for(shape)` gives the filter for a batch of that
    shape (the gain search's gains are per trajectory)."""
    speeds, masses, gq = wc.start_speeds_mps, np.asarray(wc.masses_kg), np.asarray(gears)
    shape = lead + (len(gaps), len(closing), len(speeds), len(masses))
    min_h = np.full(shape, np.nan)
    worst = np.full(shape, -1, dtype=np.int64)
    real = real_starts(wc, closing)
    for s, v in enumerate(speeds):
        cols = np.nonzero(real[:, s])[0]
        batch = lead + (len(gaps), len(cols), len(masses), len(gq))
        nl = len(lead)
        pad = (None,) * nl
        g = np.broadcast_to(gaps[pad + (slice(None), None, None, None)], batch)
        c = np.broadcast_to(closing[cols][pad + (None, slice(None), None, None)], batch)
        m = np.broadcast_to(masses[pad + (None, None, slice(None), None)], batch)
        roll = plant_rollout(make_filter_for(batch), wc, g, c, np.broadcast_to(gq, batch),
                             horizon_s, v_host0=v, mass_kg=m)
        min_h[..., cols, s, :] = roll.min_h_m.min(axis=-1)
        worst[..., cols, s, :] = roll.min_h_m.argmin(axis=-1)
    return min_h, worst


def collapse(min_h: np.ndarray, adm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per (gap, closing): (min h over the admissible starts, or over every real start where
    none is admissible; whether any start is admissible), the last two axes reduced."""
    any_adm = np.asarray(adm.any(axis=(-2, -1)))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: no real start
        on_adm = np.nanmin(np.where(adm, min_h, np.nan), axis=(-2, -1))
        on_real = np.nanmin(min_h, axis=(-2, -1))
    return np.where(any_adm, on_adm, on_real), any_adm


def admissible(filt: BarrierFilter, wc: WorstCase, G: np.ndarray, C: np.ndarray,
                V: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Starts (gap, closing, start speed, mass; broadcast) whose lead is real (v - closing
    >= 0) and where the barrier's guarantee starts."""
    real = C <= V + 1e-9
    if isinstance(filt, ECBFFilter):
        adm = ecbf_admissible(filt.k1, filt.k2, G - wc.z0_m, -C)
    elif isinstance(filt, StoppingFilter):
        s0 = FollowState(G, V, np.maximum(V - C, 0.0), 0.0, M, wc.grade,
                         filt.truck.p.n_gears, wc.dt_s)
        adm = filt.barrier(s0) >= 0
    else:
        adm = G - wc.z0_m >= 0
    return adm & real


def _edge_gap(filt: BarrierFilter, wc: WorstCase, C: np.ndarray, V: np.ndarray,
              M: np.ndarray) -> np.ndarray:
    """The smallest admissible gap of each start (the admissible set's boundary, where the
    failures lie): z0 + max(0, closing / p) for the ECBF (p its faster real root), the gap at
    which h_s = 0 for the stopping barrier (h_s is the gap plus a function of the rest)."""
    z0 = wc.z0_m
    if isinstance(filt, ECBFFilter):
        p = float(ecbf_fast_root(filt.k1, filt.k2))
        return np.full(C.shape, z0) if math.isnan(p) else z0 + np.maximum(0.0, C / p)
    if isinstance(filt, StoppingFilter):
        s0 = FollowState(np.zeros_like(C), V, np.maximum(V - C, 0.0), 0.0, M, wc.grade,
                         filt.truck.p.n_gears, wc.dt_s)
        return np.maximum(z0, -filt.barrier(s0))
    return np.full(C.shape, z0)


def off_grid_starts(filt: BarrierFilter, wc: WorstCase, n: int, gap_max_m: float,
                    closing_min_mps: float, gears: tuple[int, ...], seed: int = 0
                    ) -> dict[str, np.ndarray]:
    """`n` random admissible starts over the grid's ranges, between its points: start speed
    and mass uniform over the worst case's ranges (its one point for the paper's), closing
    speed uniform from `closing_min_mps` to the start speed, one gear request each; the gap
    uniform over [z0, `gap_max_m`] for half of them and within 5 m of the admissible edge for
    the other half (where the grid's failures lie). Drawn in rounds sized by the acceptance
    seen so far; fewer than `n` only if the admissible set is a tiny part of the ranges."""
    rng = np.random.default_rng(seed)
    lo_v, hi_v = (0.0, wc.v_max_mps) if wc.envelope else (wc.v_max_mps, wc.v_max_mps)
    lo_m, hi_m = wc.masses_kg[0], wc.masses_kg[-1]
    keep: dict[str, list[np.ndarray]] = {k: [] for k in ("gap", "closing", "v", "mass", "gear")}
    got, drawn = 0, 0
    for _ in range(OFF_GRID_ROUNDS):
        rate = max(got / drawn if drawn else 0.5, 1e-3)
        m = int(min(max(math.ceil(1.2 * (n - got) / rate), 64), OFF_GRID_ROUND_MAX))
        v, mass = rng.uniform(lo_v, hi_v, m), rng.uniform(lo_m, hi_m, m)
        c = rng.uniform(closing_min_mps, np.maximum(v, closing_min_mps))
        edge = _edge_gap(filt, wc, c, v, mass)
        near = rng.random(m) < 0.5
        gap = np.where(near, edge + rng.uniform(0.0, 5.0, m),
                       rng.uniform(wc.z0_m, gap_max_m, m))
        ok = admissible(filt, wc, gap, c, v, mass) & (gap <= gap_max_m)
        for k, x in zip(keep, (gap, c, v, mass, rng.choice(np.asarray(gears), m)),
                        strict=True):
            keep[k].append(x[ok])
        got, drawn = got + int(ok.sum()), drawn + m
        if got >= n:
            break
    return {k: np.concatenate(x)[:n] for k, x in keep.items()}


def off_grid_check(filt: BarrierFilter, wc: WorstCase, n: int, gap_max_m: float,
                   closing_min_mps: float, gears: tuple[int, ...], horizon_s: float, seed: int
                   ) -> OffGrid:
    """The plant check from `off_grid_starts`: how many end unsafe, and the worst start."""
    st = off_grid_starts(filt, wc, n, gap_max_m, closing_min_mps, gears, seed)
    if st["gap"].size == 0:
        return {"requested": n, "samples": 0, "seed": seed, "unsafe": 0, "min_h_m": None,
                "worst_initial": None}
    mh = plant_rollout(filt, wc, st["gap"], st["closing"], st["gear"], horizon_s,
                       v_host0=st["v"], mass_kg=st["mass"]).min_h_m
    i = int(np.argmin(mh))
    return {"requested": n, "samples": int(mh.size), "seed": seed,
            "unsafe": int(np.sum(mh < -H_TOL_M)),
            "min_h_m": float(mh[i]),
            "worst_initial": {"gap_m": float(st["gap"][i]),
                              "closing_mps": float(st["closing"][i]),
                              "gear_request": int(st["gear"][i]),
                              "v_host_mps": float(st["v"][i]),
                              "mass_kg": float(st["mass"][i])}}
