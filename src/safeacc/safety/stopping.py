"""The stopping-distance barrier (SPEC 5's stronger check): holds where the paper's ECBF cannot.

h_s = z - (z0 + margin) - D_h(v_h) + v_l^2 / (2 b_l), where D_h is the truck's worst-case
stopping distance at T_min computed from the model (speed dependent) and b_l the lead's maximum
deceleration. It is enforced as a discrete-time first-order CBF on the env's own semi-implicit
Euler step, h_s(k+1) >= (1 - alpha dt) h_s(k), plus the one-step gap condition
z(k+1) >= z0 + margin, so it holds exactly for the plant (docs/safety.md).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any

import numpy as np

from safeacc.constants import (
    FILTER_ACCEL_MAX_MPS2,
    FILTER_SPEED_MAX_MPS,
    GRADE_MAX,
    STEP_GUARD_MARGIN_M,
    Z0_M,
)
from safeacc.errors import ConfigError
from safeacc.safety.barriers import (
    BarrierFilter,
    FollowState,
    _number,
    lead_step,
    speed_to_torque,
)
from safeacc.truck import ArrayLike, TruckModel


def sample_speeds(tm: TruckModel, grid: np.ndarray) -> np.ndarray:
    """`grid` (sorted speeds from 0) plus every speed in it where the valid-gear set or the
    clutch state changes, and just either side: where the worst over gears jumps."""
    edges = [tm.v_slip]
    for ratio in tm.ratios:
        edges += [tm.w_idle * tm.r_w / ratio, tm.w_max * tm.r_w / ratio]
    e = np.asarray(edges)
    extra = np.concatenate([e - 1e-7, e, e + 1e-7])
    return np.unique(np.concatenate([grid, extra[(extra >= 0) & (extra <= grid[-1])]]))

def decel_at_tmin(tm: TruckModel, v: ArrayLike, mass: float, grade: float) -> np.ndarray:
    """Smallest deceleration at full braking over the gears valid at each speed v [m/s^2]."""
    v = np.asarray(v, dtype=float)
    gears = np.arange(1, tm.p.n_gears + 1)
    lo, hi = tm.valid_gear_range(v)
    vv = v[..., None]
    t_min, _ = tm.traction_limits(vv, gears, mass)
    dec = -tm.acceleration(vv, gears, mass, grade, t_min)
    valid = (gears >= lo[..., None]) & (gears <= hi[..., None])
    return np.where(valid, dec, np.inf).min(axis=-1)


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

    def __init__(self, truck: TruckModel | None = None, z0_m: float = Z0_M, alpha: float = 1.0,
                 lead_decel_mps2: float = 5.0, margin_m: float = STEP_GUARD_MARGIN_M,
                 mass_step_kg: float = 50.0, grade_step: float = 0.005, du_mps: float = 0.1,
                 v_top_mps: float = 60.0, decel_safety: float = 0.99,
                 cache_size: int = 4096) -> None:
        super().__init__(truck, z0_m)
        alpha, lead_decel_mps2, margin_m, mass_step_kg, grade_step, du_mps, v_top_mps, \
            decel_safety, cache_n = (_number(v, k) for k, v in (
                ("alpha", alpha), ("lead_decel", lead_decel_mps2), ("margin", margin_m),
                ("mass step", mass_step_kg), ("grade step", grade_step), ("du", du_mps),
                ("v_top", v_top_mps), ("decel_safety", decel_safety),
                ("cache_size", cache_size)))
        checks = [(alpha, alpha > 0, "alpha must be > 0"),
                  (lead_decel_mps2, 0.1 <= lead_decel_mps2 <= FILTER_ACCEL_MAX_MPS2,
                   f"lead_decel must be in [0.1, {FILTER_ACCEL_MAX_MPS2:g}] m/s^2"),
                  (margin_m, margin_m >= 0, "margin must be >= 0"),
                  (mass_step_kg, 1.0 <= mass_step_kg <= 1000.0, "mass step in [1, 1000] kg"),
                  # a table row's code holds grade cells in [-4096, 4096)
                  (grade_step, GRADE_MAX / 4000.0 <= grade_step <= 0.1,
                   f"grade step in [{GRADE_MAX / 4000.0:g}, 0.1]"),
                  (du_mps, 0.01 <= du_mps <= 1, "du in [0.01, 1] m/s"),
                  (v_top_mps, 1 < v_top_mps <= FILTER_SPEED_MAX_MPS,
                   f"v_top in (1, {FILTER_SPEED_MAX_MPS:g}] m/s"),
                  (decel_safety, 0 < decel_safety <= 1, "decel_safety in (0, 1]"),
                  (cache_n, cache_n >= 1, "cache_size >= 1")]
        for value, ok, msg in checks:  # each message names its own number (NaN fails `ok`)
            if not (ok and np.isfinite(value)):
                raise ConfigError(f"stopping barrier: {msg} and finite, got {value:g}")
        self.alpha = float(alpha)
        self.b_l = float(lead_decel_mps2)
        self.margin = float(margin_m)
        self.dm = float(mass_step_kg)
        self.dg = float(grade_step)
        self.du = float(du_mps)
        self.v_top = float(v_top_mps)
        self.n = int(math.ceil(v_top_mps / du_mps)) + 1
        self.u = np.arange(self.n) * self.du
        self.safety = float(decel_safety)
        self._corner_cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._stores: dict[float, _TableStore] = {}
        self._cache_size = int(cache_n)
        self._samples = self._sample_speeds()

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "alpha": self.alpha, "lead_decel_mps2": self.b_l,
                "margin_m": self.margin, "mass_step_kg": self.dm, "grade_step": self.dg,
                "du_mps": self.du, "v_top_mps": self.v_top,
                "decel_safety": self.safety}

    # ------------------------------------------------------------ worst-case deceleration
    def _sample_speeds(self) -> np.ndarray:
        """Grid speeds plus every speed where the valid-gear set or the clutch state changes."""
        return sample_speeds(self.truck, self.u)

    def decel_at_tmin(self, v: ArrayLike, mass: float, grade: float) -> np.ndarray:
        """Smallest deceleration at full braking over the gears valid at each speed v [m/s^2]."""
        return decel_at_tmin(self.truck, v, mass, grade)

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
        """Worst-case distance the truck needs to stop from speed v at full braking [m]
        (ConfigError for a mass or grade outside the filter's admissible ranges)."""
        v = np.asarray(v, dtype=float)
        lo, hi = self.mass_range_kg
        m, g = np.asarray(mass, dtype=float), np.asarray(grade, dtype=float)
        if not (np.all((m >= lo) & (m <= hi)) and np.all(np.abs(g) <= GRADE_MAX)):
            raise ConfigError(f"stopping distance: mass must be in {lo:g}-{hi:g} kg and "
                              f"|grade| <= {GRADE_MAX:g}, got {mass}, {grade}")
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
        """h_s = z - (z0 + margin) - D_h(v_h) + v_l^2 / (2 b_l) [m]; -inf where the state is
        not admissible (`BarrierFilter.admissible`)."""
        ok = self.admissible(state)
        if not ok.all():
            safe, _, _ = self._sanitised(state)
            return np.where(ok, self.barrier(safe), -np.inf)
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
        bound = speed_to_torque(tm, state, v_star)
        return np.where(ok, bound, -np.inf), h, ok
