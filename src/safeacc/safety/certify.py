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
h0' + p h0 >= 0 (p the faster real root of s^2 + k2 s + k1; h0 >= 0 only for complex roots),
for the stopping barrier h_s0 >= 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import expm

from safeacc.cycles import SHIPPED, load_cycle
from safeacc.errors import ConfigError
from safeacc.io import atomic_savefig
from safeacc.safety.ecbf import BarrierFilter, ECBFFilter, StoppingFilter, make_filter
from safeacc.truck import FollowState, TruckModel

H_TOL_M = 1e-9  # h >= -H_TOL_M counts as safe (floating-point noise only)


# ---------------------------------------------------------------- worst-case conditions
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


@dataclass(frozen=True)
class WorstCase:
    """The certification's worst case (SI units; grade is rise over run, < 0 downhill)."""

    mass_kg: float
    grade: float
    v_max_mps: float
    lead_decel_mps2: float
    z0_m: float = 5.0
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        checks = [(self.mass_kg > 0, "mass must be > 0"), (self.v_max_mps > 0, "v_max must be > 0"),
                  (self.lead_decel_mps2 > 0, "lead deceleration must be > 0"),
                  (self.z0_m >= 0, "z0 must be >= 0"), (0 < self.dt_s <= 1, "dt in (0, 1] s"),
                  (abs(self.grade) < 0.5, "|grade| must be < 0.5")]
        vals = [self.mass_kg, self.grade, self.v_max_mps, self.lead_decel_mps2, self.z0_m,
                self.dt_s]
        if not np.all(np.isfinite(vals)):
            raise ConfigError(f"worst case must be finite numbers, got {vals}")
        for ok, msg in checks:
            if not ok:
                raise ConfigError(msg)


def default_worst_case(truck: TruckModel | None = None, mass_kg: float | None = None,
                       grade: float = -0.05, v_max_mps: float | None = None,
                       lead_decel_mps2: float | None = None, z0_m: float = 5.0,
                       dt_s: float = 0.1) -> WorstCase:
    """Defaults: heaviest preset mass, 5 % downhill, flat-road top speed at that mass, the
    largest lead deceleration in the six shipped cycles."""
    tm = truck or TruckModel()
    m = float(mass_kg) if mass_kg is not None else float(tm.p.mass_range_kg[1])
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
    m_eq = truck.equivalent_mass(v, gears, wc.mass_kg)
    f_r = truck.resistance(v, wc.mass_kg, wc.grade)
    a_l = -wc.lead_decel_mps2
    mu_tmax = a_l + f_r / m_eq - t_max / (m_eq * truck.r_w)
    mu_tmin = a_l + f_r / m_eq - t_min / (m_eq * truck.r_w)
    return float(np.min(mu_tmax)), float(np.min(mu_tmin))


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
               mu_tmin_xrm: float, dt: float = 0.1, t_inf: float = 60.0) -> Alg1Result:
    """The paper's Algorithm 1, batched: saturate mu, advance the exact ZOH step, mu = -K eta.

    mu starts at -K eta0 (mu_0); h and h' are recorded from t = 0 to t_inf."""
    if not mu_tmax_xrm <= mu_tmin_xrm:
        raise ConfigError(f"need mu_Tmax_xrm <= mu_Tmin_xrm, got {mu_tmax_xrm} > {mu_tmin_xrm}")
    if not (dt > 0 and t_inf > 0):
        raise ConfigError("dt and t_inf must be > 0")
    k1, k2, h, hd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, k2, h0, h_dot0)))
    phi, gam = double_integrator_zoh(dt)
    n = int(math.ceil(t_inf / dt - 1e-9))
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
    """Initial states the ECBF guarantee covers: h0 >= 0 and h0' + p h0 >= 0 (p the faster
    real root of s^2 + k2 s + k1; only h0 >= 0 when the roots are complex)."""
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
    dec = StoppingFilter(tm).decel_at_tmin(np.linspace(0.0, wc.v_max_mps, 200), wc.mass_kg,
                                           wc.grade)
    b_min = max(float(dec.min()), 0.1)
    t_end = float(v_l.max(initial=0.0)) / b_l + wc.v_max_mps / b_min + horizon_s
    n = int(math.ceil(t_end / dt))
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
        v_l1 = np.maximum(v_l - b_l * dt, 0.0)
        d_l = np.where(v_l - b_l * dt < 0.0, v_l**2 / (2.0 * b_l), 0.5 * (v_l + v_l1) * dt)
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
@dataclass
class Region:
    """Grid of initial conditions: min h per point, safe and admissible masks (gap x closing)."""

    gaps_m: np.ndarray
    closing_mps: np.ndarray
    min_h_m: np.ndarray
    safe: np.ndarray
    admissible: np.ndarray

    @property
    def certified(self) -> bool:
        """Every admissible grid point stays safe."""
        return bool(np.all(self.safe[self.admissible]))

    def worst(self) -> tuple[int, int]:
        """Index of the admissible point with the smallest min h."""
        mh = np.where(self.admissible, self.min_h_m, np.inf)
        i, j = np.unravel_index(int(np.argmin(mh)), mh.shape)
        return int(i), int(j)

    def min_safe_gap(self) -> np.ndarray:
        """Per closing speed, the smallest gap from which every larger grid gap is safe
        (NaN if none)."""
        out = np.full(len(self.closing_mps), np.nan)
        for j in range(len(self.closing_mps)):
            bad = np.nonzero(~self.safe[:, j])[0]
            k = 0 if len(bad) == 0 else bad[-1] + 1
            if k < len(self.gaps_m):
                out[j] = self.gaps_m[k]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able grid, masks and summary numbers."""
        adm = self.admissible
        return {
            "gaps_m": self.gaps_m.tolist(), "closing_mps": self.closing_mps.tolist(),
            "min_h_m": np.round(self.min_h_m, 4).tolist(), "safe": self.safe.tolist(),
            "admissible": adm.tolist(),
            "certified_fraction_of_admissible": (float(self.safe[adm].mean()) if adm.any()
                                                 else float("nan")),
            "min_safe_gap_m_per_closing": [None if np.isnan(x) else float(x)
                                           for x in self.min_safe_gap()],
        }


@dataclass
class Certificate:
    """Everything `safeacc certify` reports."""

    barrier: str
    params: dict[str, float]
    worst_case: WorstCase
    mu_tmax_xrm: float
    mu_tmin_xrm: float
    plant: Region
    plant_worst_trace: dict[str, list[float]]
    alg1: Region | None = None
    alg1_worst_trace: dict[str, list[float]] | None = None
    plant_safe_trace: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def certified(self) -> bool:
        """Plant check and (ECBF) Algorithm 1 both certified on their admissible sets."""
        return self.plant.certified and (self.alg1 is None or self.alg1.certified)

    @property
    def min_h_m(self) -> float:
        """Smallest min h of the plant check over the admissible starts [m]."""
        return float(np.min(np.where(self.plant.admissible, self.plant.min_h_m, np.inf)))

    def to_dict(self) -> dict[str, Any]:
        """Everything as JSON-able values (keys: certified, min_h_m, plant, algorithm1...)."""
        wc = self.worst_case
        d: dict[str, Any] = {
            "certified": self.certified,
            "min_h_m": self.min_h_m,
            "barrier": self.barrier, **self.params,
            "worst_case": {"mass_kg": wc.mass_kg, "grade": wc.grade, "v_max_mps": wc.v_max_mps,
                           "lead_decel_mps2": wc.lead_decel_mps2, "z0_m": wc.z0_m,
                           "dt_s": wc.dt_s, "mu_tmax_xrm_mps2": self.mu_tmax_xrm,
                           "mu_tmin_xrm_mps2": self.mu_tmin_xrm},
            "plant": {"certified": self.plant.certified, "min_h_m": self.min_h_m,
                      "worst_initial": self.plant_worst_trace["initial"],
                      "t_s": self.plant_worst_trace["t_s"], "h_m": self.plant_worst_trace["h_m"],
                      "region": self.plant.to_dict(),
                      "edge_trace": self.plant_safe_trace},
        }
        if self.alg1 is not None and self.alg1_worst_trace is not None:
            a = self.alg1
            d["algorithm1"] = {
                "certified": a.certified,
                "min_h_m": float(np.min(np.where(a.admissible, a.min_h_m, np.inf))),
                "paper_criterion_h_final_positive": self.alg1_worst_trace["h_final_m"] > 0,
                "worst_initial": self.alg1_worst_trace["initial"],
                "t_s": self.alg1_worst_trace["t_s"], "h_m": self.alg1_worst_trace["h_m"],
                "region": a.to_dict()}
        d.update(self.extra)
        return d


def default_grid(wc: WorstCase, gap_max_m: float = 200.0, gap_step_m: float = 2.5,
                 closing_step_mps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Initial gaps z0..gap_max and closing speeds -5..v_max (lead from v_max + 5 down to 0)."""
    gaps = np.arange(wc.z0_m, gap_max_m + 1e-9, gap_step_m)
    closing = np.arange(-5.0, wc.v_max_mps + 1e-9, closing_step_mps)
    return gaps, closing


def certify(barrier: str = "ecbf", k1: float = 0.2, k2: float = 5.0,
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
    plant_trace = {"initial": {"gap_m": float(gaps[i]), "closing_mps": float(closing[j]),
                               "gear_request": int(gears[worst_gear])},
                   "t_s": np.round(tr.t_s, 3).tolist(),
                   "h_m": np.round(tr.h_m[worst_gear], 4).tolist(),
                   "v_host_mps": np.round(tr.v_host_mps[worst_gear], 4).tolist(),
                   "v_lead_mps": np.round(tr.v_lead_mps[worst_gear], 4).tolist()}
    # for the plot: the smallest safe start at zero closing speed (the edge of the region)
    j0 = int(np.argmin(np.abs(closing)))
    g_safe = plant.min_safe_gap()[j0]
    safe_trace = None
    if np.isfinite(g_safe):
        ts = plant_rollout(filt, wc, g_safe, closing[j0], np.asarray(gears), horizon_s,
                           trace=True)
        k = int(np.argmin(ts.min_h_m))
        safe_trace = {"initial": {"gap_m": float(g_safe), "closing_mps": float(closing[j0]),
                                  "gear_request": int(gears[k])},
                      "t_s": np.round(ts.t_s, 3).tolist(), "h_m": np.round(ts.h_m[k], 4).tolist()}
    params = {"k1": float(k1), "k2": float(k2)} if barrier == "ecbf" else {
        k: float(v) for k, v in barrier_kwargs.items()}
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
                horizon_s: float = 30.0, t_inf_s: float = 60.0) -> list[dict[str, Any]]:
    """Which (k1, k2) on a grid are certified (Algorithm 1 and plant) for the worst case, over
    the admissible part of a coarse grid of initial (gap, closing) and on its zero-closing
    column alone (steady following: host and lead at top speed, then the lead brakes, the
    paper's narrative); the plant runs every gain in one batch."""
    tm = truck or TruckModel()
    wc = wc or default_worst_case(tm)
    gaps = np.asarray(np.arange(wc.z0_m, 150.0 + 1e-9, 5.0) if gaps_m is None else gaps_m,
                      dtype=float)
    closing = np.asarray(np.arange(0.0, wc.v_max_mps + 1e-9, 4.0) if closing_mps is None
                         else closing_mps, dtype=float)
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
    filt = ECBFFilter(tm, wc.z0_m, k1b, k2b)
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


# ---------------------------------------------------------------- plot
def plot_certificate(cert: Certificate, path: str, clip_m: float = 50.0) -> None:
    """h(t) at the worst admissible initial state, and the certified regions (plant and, for the
    ECBF, Algorithm 1) over initial (gap, closing speed); written atomically."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    regions = [("plant (TruckModel + filter, lead stops)", cert.plant)]
    if cert.alg1 is not None:
        regions.append(("Algorithm 1 (virtual double integrator)", cert.alg1))
    fig, axes = plt.subplots(1, 1 + len(regions), figsize=(5.2 * (1 + len(regions)), 4.4))
    ax = axes[0]
    tr = cert.plant_worst_trace
    ini = tr["initial"]
    ax.plot(tr["t_s"], tr["h_m"], "C3", lw=1.4,
            label=f"plant, worst admissible start: gap {ini['gap_m']:g} m, closing "
                  f"{ini['closing_mps']:g} m/s, gear req {ini['gear_request']}")
    top = max(tr["h_m"])
    if cert.plant_safe_trace is not None:
        e = cert.plant_safe_trace
        ax.plot(e["t_s"], e["h_m"], "C2", lw=1.4,
                label=f"plant, smallest safe gap at closing {e['initial']['closing_mps']:g}"
                      f" m/s: {e['initial']['gap_m']:g} m (gear req "
                      f"{e['initial']['gear_request']})")
        top = max(top, max(e["h_m"]))
    if cert.alg1_worst_trace is not None:
        a = cert.alg1_worst_trace
        ax.plot(a["t_s"], a["h_m"], "C1--", lw=1.2,
                label=f"Alg. 1, worst admissible start: gap {a['initial']['gap_m']:g} m, "
                      f"closing {a['initial']['closing_mps']:g} m/s")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylim(-clip_m, top * 1.1 + 1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"h = z - z0 [m] (axis cut at -{clip_m:g})")
    verdict = "CERTIFIED" if cert.certified else "NOT certified"
    gains = (f"K=[{cert.params.get('k1', 0):g}, {cert.params.get('k2', 0):g}]"
             if cert.barrier == "ecbf" else "stopping barrier")
    ax.set_title(f"{gains}: {verdict}, min h {cert.min_h_m:.2f} m", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    for ax, (title, reg) in zip(axes[1:], regions, strict=True):
        ext = [reg.closing_mps[0], reg.closing_mps[-1], reg.gaps_m[0], reg.gaps_m[-1]]
        im = ax.imshow(np.clip(reg.min_h_m, -clip_m, clip_m), origin="lower", aspect="auto",
                       extent=ext, cmap="RdYlGn", vmin=-clip_m, vmax=clip_m)
        cc, gg = np.meshgrid(reg.closing_mps, reg.gaps_m)
        if reg.safe.any() and (~reg.safe).any():
            ax.contour(cc, gg, reg.safe.astype(float), levels=[0.5], colors="k",
                       linewidths=1.2)
        if reg.admissible.any() and (~reg.admissible).any():
            ax.contour(cc, gg, reg.admissible.astype(float), levels=[0.5], colors="b",
                       linewidths=1.0, linestyles="--")
        ax.set_xlabel("initial closing speed v_h - v_l [m/s]")
        ax.set_ylabel("initial gap [m]")
        ax.set_title(f"{title}\nblack: safe boundary, blue dashed: admissible set", fontsize=9)
        fig.colorbar(im, ax=ax, label=f"min h [m] (clipped at +-{clip_m:g})")
    wc = cert.worst_case
    fig.suptitle(f"safeacc certify: {wc.mass_kg:g} kg, grade {wc.grade:g}, v_max "
                 f"{wc.v_max_mps:.1f} m/s, lead decel {wc.lead_decel_mps2:.2f} m/s^2, "
                 f"dt {wc.dt_s:g} s", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path)
    plt.close(fig)
