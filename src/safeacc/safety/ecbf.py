"""Safety filters on the wheel torque (SPEC 5): the paper's ECBF and a stopping-distance barrier.

Both barriers turn the safety condition into one upper bound on the traction torque T_t, so the
one-variable QP of the paper's equation (16),

    min 0.5 (T_t - T_a)^2   s.t.  T_t <= bound,  T_min <= T_t <= T_max,

has the exact solution `clip(T_a, T_min, min(bound, T_max))`; when `bound < T_min` it is
infeasible and the filter applies T_min (full braking). The maths here depends only on the
truck model (`safeacc.truck`) and is batch-first like it: every field of a `FollowState` may be
an array. `SafetyFilter` at the bottom plugs a filter into `TruckACCEnv` as a Gymnasium
wrapper.

Barriers
--------
* ``"ecbf"`` (the paper, default): h = z - z0, h' = v_l - v_h,
  mu = h'' = a_l + F_r/m_eq - T_t/(m_eq r_w) >= -k1 h - k2 h', i.e.
  T_t <= r_w (m_eq (a_l + k1 h + k2 h') + F_r), with the truck model's own m_eq and F_r.
  The condition is imposed at each 0.1 s sample (continuous-time condition, zero-order hold),
  exactly as the paper writes it. Because the env integrates semi-implicit Euler
  (x += (v + a dt) dt) the continuous condition lets the gap shrink by up to 0.5 a dt^2 per
  step while riding h = 0; with `step_guard=True` (default) the bound is also capped by the
  one-step condition z(k+1) >= z0 + margin on the env's exact update (`step_guard=False` is
  the bare paper condition).
* ``"stopping"``: h_s = z - (z0 + margin) - D_h(v_h) + v_l^2 / (2 b_l), where D_h is the
  truck's worst-case stopping distance at T_min computed from the model (speed dependent, see
  `StoppingFilter`) and b_l the lead's maximum deceleration. It is enforced as a discrete-time
  first-order CBF on the env's own semi-implicit Euler step, h_s(k+1) >= (1 - alpha dt) h_s(k),
  plus the one-step gap condition z(k+1) >= z0 + margin, so it holds exactly for the plant.

`SafetyFilterVec` does the same for `TruckACCVecEnv` (one batched call per physics step).
See docs/safety.md for the choices and the measured numbers.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from safeacc.errors import ConfigError
from safeacc.truck import ArrayLike, FollowState, TruckModel

BARRIERS = ("ecbf", "stopping")
REPLAY_ACTIONS = ("applied", "proposed")
INTERVENTION_TOL_NM = 1e-3  # |applied - clip(proposed)| above this counts as an intervention


@dataclass(frozen=True)
class FilterResult:
    """One filter evaluation (arrays, batch-first): the QP's answer and what it was made of.

    `h` is the barrier value (z - z0 for the ECBF, h_s for the stopping barrier); `bound` the
    barrier's upper bound on T_t (N m, may be -inf when no torque can satisfy it); `feasible`
    says the bound lies at or above T_min; `intervened` that the applied torque differs from the
    proposal clipped to the actuator limits (or the proposal was NaN/inf)."""

    applied_nm: np.ndarray
    proposed_nm: np.ndarray
    bound_nm: np.ndarray
    t_min_nm: np.ndarray
    t_max_nm: np.ndarray
    h: np.ndarray
    feasible: np.ndarray
    intervened: np.ndarray


def solve_qp(proposed: ArrayLike, bound: ArrayLike, t_min: ArrayLike, t_max: ArrayLike,
             feasible: ArrayLike | None = None) -> np.ndarray:
    """Exact solution of eq. (16) with torque limits: clip to the bound, then to [T_min, T_max];
    T_min where infeasible (bound < T_min, or `feasible` False) or the proposal is NaN."""
    p = np.asarray(proposed, dtype=float)
    bound = np.asarray(bound, dtype=float)
    t_min = np.asarray(t_min, dtype=float)
    ok = bound >= t_min  # False for NaN bounds too
    if feasible is not None:
        ok = ok & np.asarray(feasible, dtype=bool)
    upper = np.minimum(bound, t_max)
    x = np.where(np.isnan(p), t_min, p)  # NaN: no usable proposal -> the safe extreme
    out = np.minimum(np.maximum(x, t_min), upper)
    return np.where(ok, out, t_min)


def lead_step(v_lead: ArrayLike, a_lead: ArrayLike, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(speed, distance) of the lead after dt at constant a_l, stopping at 0 (exact)."""
    v_l = np.maximum(np.asarray(v_lead, dtype=float), 0.0)
    a_l = np.asarray(a_lead, dtype=float)
    v_end = v_l + a_l * dt
    stops = v_end < 0.0
    d_stop = v_l**2 / (2.0 * np.abs(np.where(stops, a_l, 1.0)))
    v_l1 = np.maximum(v_end, 0.0)
    return v_l1, np.where(stops, d_stop, 0.5 * (v_l + v_l1) * dt)


def step_gap_bound(truck: TruckModel, state: FollowState, z0: float, margin: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-step guard z(k+1) >= z0 + margin on the env's semi-implicit Euler step: returns
    (torque bound, largest next host speed V_g, whether V_g >= 0)."""
    dt = float(state.dt_s)
    _, d_l = lead_step(state.v_lead_mps, state.lead_accel_mps2, dt)
    v_g = (np.asarray(state.gap_m, dtype=float) + d_l - z0 - margin) / dt
    return _speed_to_torque(truck, state, v_g), v_g, v_g >= 0.0


def _speed_to_torque(truck: TruckModel, state: FollowState, v_next: ArrayLike) -> np.ndarray:
    """Largest T_t with max(0, v + a(T) dt) <= v_next (v_next >= 0): r_w (m_eq a + F_r)."""
    dt = float(state.dt_s)
    v_h = np.asarray(state.v_host_mps, dtype=float)
    m_eq = truck.equivalent_mass(v_h, state.gear, state.mass_kg)
    f_r = truck.resistance(v_h, state.mass_kg, state.grade)
    return truck.r_w * (m_eq * (np.asarray(v_next, dtype=float) - v_h) / dt + f_r)


@dataclass(frozen=True)
class ScalarResult:
    """`FilterResult` of one state, as plain Python floats and bools."""

    applied_nm: float
    proposed_nm: float
    bound_nm: float
    t_min_nm: float
    t_max_nm: float
    h: float
    feasible: bool
    intervened: bool


def _lead_step_scalar(v_l: float, a_l: float, dt: float) -> tuple[float, float]:
    v_l = max(v_l, 0.0)
    v_end = v_l + a_l * dt
    if v_end < 0.0:
        return 0.0, v_l * v_l / (2.0 * abs(a_l))
    return v_end, 0.5 * (v_l + v_end) * dt


class BarrierFilter:
    """Common part of the torque filters: limits, QP clip, intervention flags.

    Subclasses implement `torque_bound(state) -> (bound, h, ok)`."""

    name = "barrier"

    def __init__(self, truck: TruckModel | None = None, z0_m: float = 5.0) -> None:
        if not (np.isfinite(z0_m) and z0_m >= 0):
            raise ConfigError(f"z0 must be a finite number >= 0, got {z0_m}")
        self.truck = truck if truck is not None else TruckModel()
        self.z0 = float(z0_m)

    def torque_bound(self, state: FollowState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(upper bound on T_t [N m], barrier value h, barrier-side feasibility)."""
        raise NotImplementedError

    def __call__(self, state: FollowState, proposed: ArrayLike) -> FilterResult:
        """Project `proposed` wheel torque(s) onto the safe set for `state` (batched)."""
        p = np.asarray(proposed, dtype=float)
        t_min, t_max = self.truck.traction_limits(state.v_host_mps, state.gear, state.mass_kg)
        bound, h, ok = self.torque_bound(state)
        feasible = ok & (bound >= t_min)
        applied = solve_qp(p, bound, t_min, t_max, feasible)
        finite = np.isfinite(p)
        plant = np.minimum(np.maximum(p, t_min), t_max)  # NaN stays NaN: no warning
        changed = np.abs(applied - plant) > INTERVENTION_TOL_NM
        intervened = ~finite | changed
        return FilterResult(applied, p, bound, t_min, t_max, h, feasible, intervened)

    def safe_torque(self, state: FollowState, proposed: ArrayLike) -> np.ndarray:
        """Only the applied torque (the env's `torque_filter` signature, batched)."""
        return self(state, proposed).applied_nm

    def filter_scalar(self, state: FollowState, proposed: float) -> ScalarResult:
        """`__call__` for one state in plain floats (the env's 0.1 s hot path, ~4x faster);
        the same maths, checked against the batched path in the tests."""
        v = float(state.v_host_mps)
        t_lo, t_hi = self.truck.traction_limits(v, int(state.gear), float(state.mass_kg))
        t_min, t_max = float(t_lo), float(t_hi)
        bound, h, ok = self._bound_scalar(state)
        feasible = ok and bound >= t_min
        p = float(proposed)
        if feasible and p == p:  # p == p: not NaN
            applied = min(max(p, t_min), min(bound, t_max))
        else:
            applied = t_min
        intervened = not math.isfinite(p) or abs(applied - min(max(p, t_min), t_max)) \
            > INTERVENTION_TOL_NM
        return ScalarResult(applied, p, bound, t_min, t_max, h, feasible, intervened)

    def _bound_scalar(self, state: FollowState) -> tuple[float, float, bool]:
        b, h, ok = self.torque_bound(state)
        return float(b), float(h), bool(ok)

    def _meq_fr(self, state: FollowState) -> tuple[float, float]:
        tm = self.truck
        v, m = float(state.v_host_mps), float(state.mass_kg)
        return (float(tm.equivalent_mass(v, int(state.gear), m)),
                float(tm.resistance(v, m, float(state.grade))))


class ECBFFilter(BarrierFilter):
    """The paper's exponential CBF: mu >= -k1 (z - z0) - k2 (v_l - v_h), exact model m_eq, F_r.

    k1, k2 may be arrays (broadcast against the state) so a gain grid runs in one call."""

    name = "ecbf"

    def __init__(self, truck: TruckModel | None = None, z0_m: float = 5.0,
                 k1: ArrayLike = 0.2, k2: ArrayLike = 5.0, step_guard: bool = True,
                 margin_m: float = 0.02) -> None:
        super().__init__(truck, z0_m)
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise ConfigError(f"margin must be a finite number >= 0, got {margin_m}")
        self.step_guard = bool(step_guard)
        self.margin = float(margin_m)
        k1a, k2a = np.asarray(k1, dtype=float), np.asarray(k2, dtype=float)
        if not (np.all(np.isfinite(k1a)) and np.all(np.isfinite(k2a))
                and np.all(k1a > 0) and np.all(k2a > 0)):
            raise ConfigError(f"ECBF gains must be finite and > 0, got k1={k1}, k2={k2}")
        self.k1 = k1a if k1a.ndim else float(k1a)
        self.k2 = k2a if k2a.ndim else float(k2a)

    def mu(self, state: FollowState, torque: ArrayLike) -> np.ndarray:
        """Virtual input mu = h'' = a_l + F_r/m_eq - T_t/(m_eq r_w) (SPEC 5) for a torque."""
        tm = self.truck
        m_eq = tm.equivalent_mass(state.v_host_mps, state.gear, state.mass_kg)
        f_r = tm.resistance(state.v_host_mps, state.mass_kg, state.grade)
        return (np.asarray(state.lead_accel_mps2, dtype=float) + f_r / m_eq
                - np.asarray(torque, dtype=float) / (m_eq * tm.r_w))

    def torque_bound(self, state: FollowState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """T_t <= r_w (m_eq (a_l + k1 h + k2 h') + F_r): mu >= -K eta solved for T_t."""
        tm = self.truck
        v_h = np.asarray(state.v_host_mps, dtype=float)
        h = np.asarray(state.gap_m, dtype=float) - self.z0
        h_dot = np.asarray(state.v_lead_mps, dtype=float) - v_h
        m_eq = tm.equivalent_mass(v_h, state.gear, state.mass_kg)
        f_r = tm.resistance(v_h, state.mass_kg, state.grade)
        rhs = np.asarray(state.lead_accel_mps2, dtype=float) + self.k1 * h + self.k2 * h_dot
        bound = tm.r_w * (m_eq * rhs + f_r)
        if not self.step_guard:
            return bound, h, np.ones(np.shape(bound), dtype=bool)
        b_g, _, ok = step_gap_bound(tm, state, self.z0, self.margin)
        return np.where(ok, np.minimum(bound, b_g), -np.inf), h, ok

    def _bound_scalar(self, state: FollowState) -> tuple[float, float, bool]:
        if not (isinstance(self.k1, float) and isinstance(self.k2, float)):
            return super()._bound_scalar(state)
        r_w = self.truck.r_w
        m_eq, f_r = self._meq_fr(state)
        v_h, v_l, a_l = float(state.v_host_mps), float(state.v_lead_mps), \
            float(state.lead_accel_mps2)
        z = float(state.gap_m)
        h = z - self.z0
        bound = r_w * (m_eq * (a_l + self.k1 * h + self.k2 * (v_l - v_h)) + f_r)
        if not self.step_guard:
            return bound, h, True
        dt = float(state.dt_s)
        _, d_l = _lead_step_scalar(v_l, a_l, dt)
        v_g = (z + d_l - self.z0 - self.margin) / dt
        if v_g < 0.0:
            return -math.inf, h, False
        return min(bound, r_w * (m_eq * (v_g - v_h) / dt + f_r)), h, True


class _TableStore:
    """Stopping-distance tables of one dt, stacked in growing arrays (one row per (mass,
    grade) cell) so a batch gathers rows by index without copying tables.

    Row arrays on the uniform speed grid u_i = i du: on [u_i, u_i+1] the truck decelerates at
    least b_i, D(u_i) = d_i, and g_i = d_i + u_i dt (for the inverse)."""

    def __init__(self, n: int, dt: float, max_rows: int) -> None:
        self.n, self.dt, self.max_rows = n, dt, max_rows
        self.index: dict[int, int] = {}
        self.b = np.empty((16, n))
        self.d = np.empty((16, n))
        self.g = np.empty((16, n))

    def clear(self) -> None:
        self.index.clear()

    def add(self, code: int, b: np.ndarray, d: np.ndarray, u: np.ndarray) -> int:
        row = len(self.index)
        if row >= len(self.b):  # grow geometrically
            for name in ("b", "d", "g"):
                old = getattr(self, name)
                new = np.empty((2 * len(old), self.n))
                new[: len(old)] = old
                setattr(self, name, new)
        self.b[row], self.d[row], self.g[row] = b, d, d + u * self.dt
        self.index[code] = row
        return row


class StoppingFilter(BarrierFilter):
    """Discrete-time CBF on h_s = z - z0 - D_h(v_h) + v_l^2/(2 b_l) (the truck's worst-case
    stopping distance against the lead's), enforced on the env's semi-implicit Euler step.

    D_h(v) = int_0^v u / b(u) du with b(u) a lower bound on the truck's deceleration at T_min
    at speed u, over every gear valid at u (the agent chooses gears), non-decreasing in u (the
    running minimum from above: the truck slows through every lower speed). It is tabulated per
    (mass, grade) cell of `mass_step_kg` x `grade_step` using the cell's corners (deceleration
    is monotone in both, so the corners bound the cell) and the model's own limits, resistance
    and equivalent mass; `decel_safety` < 1 covers what lies between grid speeds.

    Per step the filter requires v_h(k+1) <= V* with V* the largest speed for which
    h_s(k+1) >= (1 - alpha dt) h_s(k) and z(k+1) >= z0 + margin on the env's update
    v' = max(0, v + a dt), x' = x + v' dt, lead moving with its measured a_l over the step.
    Full braking satisfies both whenever h_s(k) >= 0 (the lead's term v_l^2/(2 b_l) + x_l never
    decreases when a_l >= -b_l, and braking at >= b(v) reduces D_h by more than v' dt), so the
    set {h_s >= 0} is forward invariant for the plant as long as the lead brakes at most b_l and
    mass and grade stay in their cell over the stopping horizon. `margin_m` moves the barrier's
    boundary to z0 + margin (default 2 cm): it absorbs rounding and a mis-timed a_l
    (0.5 |delta a_l| dt^2 per step) so the gap itself stays >= z0."""

    name = "stopping"

    def __init__(self, truck: TruckModel | None = None, z0_m: float = 5.0, alpha: float = 1.0,
                 lead_decel_mps2: float = 5.0, margin_m: float = 0.02,
                 mass_step_kg: float = 50.0, grade_step: float = 0.005, du_mps: float = 0.1,
                 v_top_mps: float = 60.0, decel_safety: float = 0.99,
                 cache_size: int = 4096) -> None:
        super().__init__(truck, z0_m)
        checks = [(alpha > 0, "alpha must be > 0"), (lead_decel_mps2 > 0, "lead_decel must be > 0"),
                  (margin_m >= 0, "margin must be >= 0"), (mass_step_kg > 0, "mass step > 0"),
                  (grade_step > 0, "grade step > 0"), (0 < du_mps <= 1, "du in (0, 1]"),
                  (v_top_mps > 1, "v_top > 1"), (0 < decel_safety <= 1, "decel_safety in (0, 1]")]
        for ok, msg in checks:
            if not (ok and np.isfinite([alpha, lead_decel_mps2, margin_m]).all()):
                raise ConfigError(f"stopping barrier: {msg}")
        self.alpha = float(alpha)
        self.b_l = float(lead_decel_mps2)
        self.margin = float(margin_m)
        self.dm = float(mass_step_kg)
        self.dg = float(grade_step)
        self.du = float(du_mps)
        self.n = int(math.ceil(v_top_mps / du_mps)) + 1
        self.u = np.arange(self.n) * self.du
        self.safety = float(decel_safety)
        self._corner_cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._stores: dict[float, _TableStore] = {}
        self._cache_size = int(cache_size)
        self._samples = self._sample_speeds()

    # ------------------------------------------------------------ worst-case deceleration
    def _sample_speeds(self) -> np.ndarray:
        """Grid speeds plus every speed where the valid-gear set or the clutch state changes."""
        tm = self.truck
        edges = [tm.v_slip]
        for ratio in tm.ratios:
            edges += [tm.w_idle * tm.r_w / ratio, tm.w_max * tm.r_w / ratio]
        e = np.asarray(edges)
        extra = np.concatenate([e - 1e-7, e, e + 1e-7])
        s = np.concatenate([self.u, extra[(extra >= 0) & (extra <= self.u[-1])]])
        return np.unique(s)

    def decel_at_tmin(self, v: ArrayLike, mass: float, grade: float) -> np.ndarray:
        """Smallest deceleration at full braking over the gears valid at each speed v [m/s^2]."""
        tm = self.truck
        v = np.asarray(v, dtype=float)
        gears = np.arange(1, tm.p.n_gears + 1)
        lo, hi = tm.valid_gear_range(v)
        vv = v[..., None]
        t_min, _ = tm.traction_limits(vv, gears, mass)
        dec = -tm.acceleration(vv, gears, mass, grade, t_min)
        valid = (gears >= lo[..., None]) & (gears <= hi[..., None])
        return np.where(valid, dec, np.inf).min(axis=-1)

    def _corner(self, im: int, ig: int) -> np.ndarray:
        """Non-decreasing lower bound b(u_i) on each grid cell for one (mass, grade) node."""
        key = (im, ig)
        hit = self._corner_cache.get(key)
        if hit is not None:
            self._corner_cache.move_to_end(key)
            return hit
        dec = self.decel_at_tmin(self._samples, im * self.dm, ig * self.dg)
        run = np.minimum.accumulate(dec[::-1])[::-1]  # min over all sample speeds >= s
        idx = np.searchsorted(self._samples, self.u, side="left")  # first sample >= u_i
        b = run[np.minimum(idx, len(run) - 1)] * self.safety
        b = np.maximum(b, 0.05)  # a truck that cannot brake gets a huge, finite D
        self._corner_cache[key] = b
        if len(self._corner_cache) > self._cache_size:
            self._corner_cache.popitem(last=False)
        return b

    @staticmethod
    def _code(im: Any, ig: Any, exact_m: Any, exact_g: Any) -> Any:
        """One integer per (mass cell, grade cell, on-node flags): works on ints and arrays."""
        return ((im * 8192 + (ig + 4096)) * 2 + exact_m) * 2 + exact_g

    def _build(self, store: _TableStore, code: int) -> int:
        exact_g, rest = code % 2, code // 2
        exact_m, rest = rest % 2, rest // 2
        im, ig = rest // 8192, rest % 8192 - 4096
        ms = (im,) if exact_m else (im, im + 1)
        gs = (ig,) if exact_g else (ig, ig + 1)
        b = np.min([self._corner(a, c) for a in ms for c in gs], axis=0)
        d = np.concatenate([[0.0], np.cumsum(np.diff(self.u**2) / (2.0 * b[:-1]))])
        return store.add(code, b, d, self.u)

    def _store(self, dt: float) -> _TableStore:
        st = self._stores.get(dt)
        if st is None:
            st = self._stores[dt] = _TableStore(self.n, dt, self._cache_size)
        return st

    def _row(self, mass: float, grade: float, dt: float) -> tuple[_TableStore, int]:
        """Store and row of one state's (mass, grade) cell (built on first use)."""
        fm, fg = mass / self.dm, grade / self.dg
        im, ig = math.floor(fm), math.floor(fg)
        code = self._code(im, ig, int(fm == im), int(fg == ig))
        st = self._store(dt)
        row = st.index.get(code)
        if row is None:
            if len(st.index) >= st.max_rows:
                st.clear()
            row = self._build(st, code)
        return st, row

    def _rows(self, mass: np.ndarray, grade: np.ndarray, dt: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The stacked (b, d, g) tables and the row index of every state."""
        if mass.ndim == 0 and grade.ndim == 0:
            st, row = self._row(float(mass), float(grade), dt)
            return st.b, st.d, st.g, np.asarray(row, dtype=np.int64)
        fm, fg = mass / self.dm, grade / self.dg
        im, ig = np.floor(fm).astype(np.int64), np.floor(fg).astype(np.int64)
        codes = self._code(im, ig, (fm == im).astype(np.int64), (fg == ig).astype(np.int64))
        uniq, inv = np.unique(codes, return_inverse=True)
        st = self._store(dt)
        missing = [c for c in uniq.tolist() if c not in st.index]
        if len(st.index) + len(missing) > st.max_rows:
            st.clear()  # bounded memory: start over (rows of this batch are rebuilt below)
            missing = uniq.tolist()
        for c in missing:
            self._build(st, c)
        rowmap = np.fromiter((st.index[c] for c in uniq.tolist()), dtype=np.int64,
                             count=len(uniq))
        return st.b, st.d, st.g, rowmap[inv].reshape(np.shape(codes))

    def stopping_distance(self, v: ArrayLike, mass: ArrayLike, grade: ArrayLike = 0.0,
                          dt: float = 0.1) -> np.ndarray:
        """Worst-case distance the truck needs to stop from speed v at full braking [m]."""
        v = np.asarray(v, dtype=float)
        b, d, _, rows = self._rows(np.asarray(mass, dtype=float), np.asarray(grade, dtype=float),
                                   dt)
        rows = np.broadcast_to(rows, np.broadcast_shapes(rows.shape, v.shape))
        return self._d_of_v(np.maximum(v, 0.0), b, d, rows)

    def _d_of_v(self, v: np.ndarray, b: np.ndarray, d: np.ndarray, rows: np.ndarray
                ) -> np.ndarray:
        i = np.minimum((v / self.du).astype(np.int64), self.n - 2)
        bi = b[rows, i]
        return d[rows, i] + (v**2 - self.u[i] ** 2) / (2.0 * bi)

    def _inverse(self, r: np.ndarray, b: np.ndarray, d: np.ndarray, g: np.ndarray,
                 rows: np.ndarray, dt: float) -> np.ndarray:
        """Largest v >= 0 with D(v) + v dt <= r (-1 where even v = 0 is too fast)."""
        n = self.n
        if rows.ndim == 0:
            i = np.searchsorted(g[int(rows), : n - 1], r, side="right") - 1
        else:  # bisection on each state's own row: largest i with g[row, i] <= r
            lo = np.zeros(rows.shape, dtype=np.int64)
            hi = np.full(rows.shape, n - 1, dtype=np.int64)
            for _ in range(int(math.ceil(math.log2(n)))):
                mid = (lo + hi) // 2
                below = g[rows, mid] <= r
                lo = np.where(below, mid, lo)
                hi = np.where(below, hi, mid)
            i = lo
        i = np.clip(i, 0, n - 2)
        bi, di, ui = b[rows, i], d[rows, i], self.u[i]
        disc = (bi * dt) ** 2 + ui**2 + 2.0 * bi * (r - di)
        v = -bi * dt + np.sqrt(np.maximum(disc, 0.0))
        return np.where(r >= -1e-9, np.maximum(v, 0.0), -1.0)  # -1e-9: rounding only

    # ------------------------------------------------------------ the constraint
    def barrier(self, state: FollowState) -> np.ndarray:
        """h_s = z - (z0 + margin) - D_h(v_h) + v_l^2 / (2 b_l) [m]."""
        mass = np.asarray(state.mass_kg, dtype=float)
        grade = np.asarray(state.grade, dtype=float)
        b, d, _, rows = self._rows(mass, grade, float(state.dt_s))
        return self._h(state, b, d, rows)

    def _h(self, state: FollowState, b: np.ndarray, d: np.ndarray, rows: np.ndarray
           ) -> np.ndarray:
        v_h = np.maximum(np.asarray(state.v_host_mps, dtype=float), 0.0)
        v_l = np.asarray(state.v_lead_mps, dtype=float)
        shape = np.broadcast_shapes(v_h.shape, v_l.shape, rows.shape,
                                    np.shape(state.gap_m))
        rows = np.broadcast_to(rows, shape)
        v_h = np.broadcast_to(v_h, shape)
        return (np.asarray(state.gap_m, dtype=float) - self.z0 - self.margin
                - self._d_of_v(v_h, b, d, rows) + v_l**2 / (2.0 * self.b_l))

    def torque_bound(self, state: FollowState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """T_t <= r_w (m_eq (V* - v_h)/dt + F_r), V* the largest safe next speed."""
        tm = self.truck
        dt = float(state.dt_s)
        mass = np.asarray(state.mass_kg, dtype=float)
        grade = np.asarray(state.grade, dtype=float)
        b, d, g, rows = self._rows(mass, grade, dt)
        h = self._h(state, b, d, rows)
        rows = np.broadcast_to(rows, h.shape)
        z = np.asarray(state.gap_m, dtype=float)
        v_l1, d_l = lead_step(state.v_lead_mps, state.lead_accel_mps2, dt)
        gamma = min(self.alpha * dt, 1.0)
        room = z + d_l - self.z0 - self.margin
        r = room + v_l1**2 / (2.0 * self.b_l) - (1.0 - gamma) * h
        v_star = np.minimum(self._inverse(r, b, d, g, rows, dt), room / dt)
        ok = v_star >= -1e-12
        v_star = np.maximum(v_star, 0.0)
        bound = _speed_to_torque(tm, state, v_star)
        return np.where(ok, bound, -np.inf), h, ok

    def _bound_scalar(self, state: FollowState) -> tuple[float, float, bool]:
        dt = float(state.dt_s)
        st, row = self._row(float(state.mass_kg), float(state.grade), dt)
        tb, td, tg = st.b[row], st.d[row], st.g[row]
        n, du = self.n, self.du
        v_h = max(float(state.v_host_mps), 0.0)
        i = min(int(v_h / du), n - 2)
        d_h = float(td[i]) + (v_h * v_h - (i * du) ** 2) / (2.0 * float(tb[i]))
        v_l, a_l, z = float(state.v_lead_mps), float(state.lead_accel_mps2), float(state.gap_m)
        z_safe = self.z0 + self.margin
        h = z - z_safe - d_h + max(v_l, 0.0) ** 2 / (2.0 * self.b_l)
        v_l1, d_l = _lead_step_scalar(v_l, a_l, dt)
        room = z + d_l - z_safe
        r = room + v_l1 * v_l1 / (2.0 * self.b_l) - (1.0 - min(self.alpha * dt, 1.0)) * h
        if r < -1e-9 or room < -1e-12 * dt:
            return -math.inf, h, False
        j = min(max(int(np.searchsorted(tg[: n - 1], r, side="right")) - 1, 0), n - 2)
        bj, uj = float(tb[j]), j * du
        disc = (bj * dt) ** 2 + uj * uj + 2.0 * bj * (r - float(td[j]))
        v_star = max(min(-bj * dt + math.sqrt(max(disc, 0.0)), room / dt), 0.0)
        m_eq, f_r = self._meq_fr(state)
        return self.truck.r_w * (m_eq * (v_star - float(state.v_host_mps)) / dt + f_r), h, True


def make_filter(barrier: str = "ecbf", truck: TruckModel | None = None, z0_m: float = 5.0,
                k1: ArrayLike = 0.2, k2: ArrayLike = 5.0, **kwargs: Any) -> BarrierFilter:
    """A filter by barrier name; `kwargs` go to the barrier (ECBF: step_guard, margin_m;
    stopping: alpha, lead_decel_mps2, margin_m, ...)."""
    if barrier == "ecbf":
        bad = set(kwargs) - {"step_guard", "margin_m"}
        if bad:
            raise ConfigError(f"ecbf barrier takes no options {sorted(bad)}")
        return ECBFFilter(truck, z0_m, k1, k2, **kwargs)
    if barrier == "stopping":
        return StoppingFilter(truck, z0_m, **kwargs)
    raise ConfigError(f"unknown barrier '{barrier}' (known: {', '.join(BARRIERS)})")


@dataclass
class PhysicsStepRecord:
    """What the wrapper saw at one 0.1 s physics step (scalars)."""

    state: FollowState
    proposed_nm: float
    applied_nm: float
    bound_nm: float
    t_min_nm: float
    t_max_nm: float
    h: float
    feasible: bool
    intervened: bool


class SafetyFilter(gym.Wrapper):
    """Gymnasium wrapper: installs a barrier filter as `env.unwrapped.torque_filter` (called by
    `TruckACCEnv` at every physics step) and reports `info["safety"]` per env step.

    info["safety"]: proposed_torque_nm, applied_torque_nm (mean over the physics steps),
    intervened (any step), interventions (count of steps where applied differs from the proposal
    clipped to [T_min, T_max], or it was NaN/inf), infeasible (count), h (min barrier value),
    bound_nm (last), feasible (all steps), applied_action (mean applied torque in action units),
    replay_action (a full 2-vector for a replay buffer: with replay_action="applied" (default)
    [applied_action, gear action as given], with "proposed" the action as given), physics_steps,
    barrier."""

    def __init__(self, env: gym.Env, k1: float = 0.2, k2: float = 5.0, barrier: str = "ecbf",
                 replay_action: str = "applied", z0_m: float | None = None,
                 **barrier_kwargs: Any) -> None:
        super().__init__(env)
        base = env.unwrapped
        for attr in ("torque_filter", "truck", "torque_to_action", "z0"):
            if not hasattr(base, attr):
                raise ConfigError(f"SafetyFilter needs a TruckACCEnv-like env (no '{attr}')")
        if replay_action not in REPLAY_ACTIONS:
            raise ConfigError(f"replay_action must be one of {REPLAY_ACTIONS}, got "
                              f"'{replay_action}'")
        self.replay_action = replay_action
        self.filter = make_filter(barrier, base.truck, base.z0 if z0_m is None else z0_m,
                                  k1, k2, **barrier_kwargs)
        self.barrier = barrier
        self.records: list[PhysicsStepRecord] = []
        self._install()

    def _install(self) -> None:
        self.env.unwrapped.torque_filter = self._on_physics_step

    def _on_physics_step(self, state: FollowState, proposed: float) -> float:
        r = self.filter.filter_scalar(state, proposed)
        self.records.append(PhysicsStepRecord(
            state, r.proposed_nm, r.applied_nm, r.bound_nm, r.t_min_nm, r.t_max_nm, r.h,
            r.feasible, r.intervened))
        return r.applied_nm

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._install()
        self.records = []
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self.records = []
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["safety"] = self.summary(action)
        return obs, reward, terminated, truncated, info

    def summary(self, action: Any) -> dict[str, Any]:
        """Aggregate the physics steps of the last env step into info["safety"]."""
        recs = self.records
        a = np.asarray(action, dtype=float).reshape(-1)
        base = self.env.unwrapped
        if recs:
            applied = float(np.mean([r.applied_nm for r in recs]))
            proposed = recs[0].proposed_nm
        else:  # nothing ran (cannot happen with TruckACCEnv); report the proposal
            proposed = float(base.action_to_torque(a[0])) if np.isfinite(a[0]) else float(a[0])
            applied = proposed
        applied_action = float(base.torque_to_action(applied))
        gear_a = float(a[1]) if a.size > 1 else 0.0
        replay = (np.array([applied_action, gear_a], dtype=np.float32)
                  if self.replay_action == "applied" else a.astype(np.float32))
        n_int = sum(r.intervened for r in recs)
        n_inf = sum(not r.feasible for r in recs)
        return {
            "barrier": self.barrier,
            "proposed_torque_nm": proposed,
            "applied_torque_nm": applied,
            "intervened": n_int > 0,
            "interventions": int(n_int),
            "infeasible": int(n_inf),
            "h": min((r.h for r in recs), default=float("nan")),
            "bound_nm": recs[-1].bound_nm if recs else float("nan"),
            "feasible": n_inf == 0,
            "applied_action": applied_action,
            "replay_action": replay,
            "physics_steps": len(recs),
        }


class SafetyFilterVec(gym.vector.VectorWrapper):
    """The same filter for `TruckACCVecEnv`: one batched filter call per physics step for all
    rows; info["safety"] holds arrays (num_envs,) with the keys of `SafetyFilter` (physics
    steps after a row's collision are not counted)."""

    def __init__(self, env: gym.vector.VectorEnv, k1: float = 0.2, k2: float = 5.0,
                 barrier: str = "ecbf", replay_action: str = "applied",
                 z0_m: float | None = None, **barrier_kwargs: Any) -> None:
        super().__init__(env)
        core = getattr(env.unwrapped, "core", None)
        if core is None or not hasattr(env.unwrapped, "torque_filter"):
            raise ConfigError("SafetyFilterVec needs a TruckACCVecEnv-like env")
        if replay_action not in REPLAY_ACTIONS:
            raise ConfigError(f"replay_action must be one of {REPLAY_ACTIONS}, got "
                              f"'{replay_action}'")
        self.core = core
        self.replay_action = replay_action
        self.barrier = barrier
        self.filter = make_filter(barrier, core.truck, core.z0 if z0_m is None else z0_m,
                                  k1, k2, **barrier_kwargs)
        self.results: list[FilterResult] = []
        env.unwrapped.torque_filter = self._on_physics_step

    def _on_physics_step(self, state: FollowState, proposed: np.ndarray) -> np.ndarray:
        r = self.filter(state, proposed)
        self.results.append(r)
        return r.applied_nm

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        self.results = []
        obs, reward, terminated, truncated, info = self.env.step(actions)
        info = dict(info)
        info["safety"] = self._summary(np.asarray(actions, dtype=float), info)
        return obs, reward, terminated, truncated, info

    def _summary(self, actions: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        res = self.results
        n = self.core.n
        a = actions.reshape(n, 2)
        if not res:
            z = np.zeros(n)
            return {"barrier": self.barrier, "interventions": z.astype(int),
                    "infeasible": z.astype(int), "intervened": z.astype(bool)}
        steps = np.asarray(info.get("sim_steps", np.full(n, len(res))))
        live = np.arange(len(res))[:, None] < steps[None, :]  # (k, n)
        applied = np.stack([np.broadcast_to(r.applied_nm, (n,)) for r in res])
        inter = np.stack([np.broadcast_to(r.intervened, (n,)) for r in res]) & live
        infeas = np.stack([~np.broadcast_to(r.feasible, (n,)) for r in res]) & live
        h = np.where(live, np.stack([np.broadcast_to(r.h, (n,)) for r in res]), np.inf)
        mean_applied = (applied * live).sum(axis=0) / np.maximum(live.sum(axis=0), 1)
        last = np.maximum(steps - 1, 0)
        bound = np.stack([np.broadcast_to(r.bound_nm, (n,)) for r in res])[last, np.arange(n)]
        applied_action = self.core.torque_to_action(mean_applied)
        replay = (np.stack([applied_action, a[:, 1]], axis=1) if self.replay_action == "applied"
                  else a).astype(np.float32)
        return {"barrier": self.barrier,
                "proposed_torque_nm": np.broadcast_to(res[0].proposed_nm, (n,)).copy(),
                "applied_torque_nm": mean_applied, "intervened": inter.any(axis=0),
                "interventions": inter.sum(axis=0), "infeasible": infeas.sum(axis=0),
                "h": h.min(axis=0), "bound_nm": bound, "feasible": ~infeas.any(axis=0),
                "applied_action": applied_action, "replay_action": replay,
                "physics_steps": steps}
