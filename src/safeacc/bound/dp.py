"""Deterministic dynamic programming for the fuel-optimal bound with perfect preview (SPEC 9).

State per stage n (time t_n = n dt): d = x_host - x_ref(t_n), the host's position ahead of the
reference controller's, and the host speed v. Control: the stage's constant acceleration
a = k dv / dt, so the next speed lands exactly on the speed grid and only d is interpolated
(linearly, on a uniform grid from d = 0 up to a bound on the reachable d).

Constraints, with margins (`BoundProblem.margin_*_m`, documented in docs/bound.md):
  z >= z0       <=>  d <= z_ref(t) - z0 - margin_z0
  z <= z_ref(t) <=>  d >= margin_ref
  v <= max(v_set, v_ref(t)), torque limits (the stage model rejects what no gear can do)
  v(T) >= v_ref(T): the episode ends no slower than the reference (and d(T) >= 0: no behind)
  optional: the ECBF filter's own condition a <= a_l + k1 (z - z0) + k2 (v_l - v) at both ends
  of the stage, so the optimum is a motion the env's safety filter lets through unchanged.
State constraints are exact penalties (`penalty_g_per_m` grams per metre of violation at each
stage end, the ECBF's per m/s^2 times dt^2): values stay finite and continuous in d, so linear
interpolation does not shrink the feasible set cell by cell (with hard constraints, +inf at
infeasible nodes, it loses up to a cell per stage at the corridor's edge, and that compounds).

Batch-first numpy: each stage evaluates every (d node, speed node, control) at once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from safeacc.bound.model import stage_distance, transition_fuel
from safeacc.bound.problem import BoundProblem, BoundSolution, Grid
from safeacc.errors import ConfigError

__all__ = ["BoundProblem", "BoundSolution", "Grid", "StageTables", "reachable_cap", "solve"]

Progress = Callable[[int, int], None]
TERMINAL_WEIGHT = 50.0  # terminal penalty per m/s short, in units of penalty_g_per_m


def _n_nodes(d_top: float, dd: float) -> int:
    """Nodes 0, dd, 2 dd, ... up to the first one at or beyond d_top."""
    return int(math.ceil(max(d_top, 0.0) / dd - 1e-9)) + 1


class StageTables:
    """Per (speed node, control) arrays shared by every stage (constant mass and grade)."""

    def __init__(self, problem: BoundProblem, grid: Grid) -> None:
        p = problem
        self.n_sub = int(round(grid.dt_s / p.dt_sim_s))
        # speed nodes up to the cap's maximum, rounded up to the grid (a reference at 15.25
        # m/s gets the node 15.3: the cap then allows up to the node at or above it)
        self.cap_nodes = np.ceil(p.speed_cap() / grid.dv_mps - 1e-9).astype(np.int64)
        self.nv = int(self.cap_nodes.max()) + 1
        self.v = np.arange(self.nv) * grid.dv_mps
        k_lo = int(math.ceil(grid.a_min_mps2 / grid.da_mps2 - 1e-9))
        k_hi = int(math.floor(grid.a_max_mps2 / grid.da_mps2 + 1e-9))
        self.k = np.arange(k_lo, k_hi + 1)
        self.a = self.k * grid.da_mps2
        i_next = np.arange(self.nv)[:, None] + self.k[None, :]
        inside = (i_next >= 0) & (i_next < self.nv)
        parts = [transition_fuel(p.truck, self.v[i:i + 16, None], self.a[None, :], p.mass_kg,
                                 p.grade, self.n_sub, p.dt_sim_s, p.gear_every)
                 for i in range(0, self.nv, 16)]  # in chunks: bounded temporaries
        fuel = np.concatenate([f for f, _ in parts])
        gear = np.concatenate([g for _, g in parts])
        self.fuel = np.where(inside, fuel, np.inf)
        self.gear = np.where((inside & np.isfinite(fuel))[:, :, None], gear, 0)  # (nv, K, p)
        self.i_next = np.clip(i_next, 0, self.nv - 1)
        self.dist = stage_distance(self.v[:, None], self.a[None, :], self.n_sub, p.dt_sim_s)
        # drop controls no speed can use (keeps the control axis short)
        used = np.isfinite(self.fuel).any(axis=0)
        self.k, self.a = self.k[used], self.a[used]
        self.fuel, self.gear = self.fuel[:, used], self.gear[:, used, :]
        self.i_next, self.dist = self.i_next[:, used], self.dist[:, used]
        if self.fuel.shape[1] == 0:
            raise ConfigError("no acceleration in the grid's control range is feasible")
        self.i0 = int(round(p.v0_mps / grid.dv_mps))
        if abs(self.i0 * grid.dv_mps - p.v0_mps) > 1e-6 or self.i0 >= self.nv:
            raise ConfigError(f"initial speed {p.v0_mps:g} m/s must be a multiple of the grid's "
                              f"dv {grid.dv_mps:g} m/s and at most v_set")


def reachable_cap(problem: BoundProblem, tables: StageTables) -> np.ndarray:
    """Upper bound on the reachable d = x_host - x_ref at each stage boundary: the d grid
    stops there. From the initial speed at d = 0, speed is bounded by v_bar (the fastest any
    speed <= v_bar can reach in a stage, within the next stage's speed cap), a stage's
    distance by the longest one any speed <= v_bar can cover ending within that cap, and d by
    the corridor's own edge z_ref - z0 (a state beyond it is never worth keeping: it has paid
    the penalty; `solve` adds slack so that arrivals just beyond it are still on the grid)."""
    n = problem.n_stages
    _, d_hi = problem.d_limits()
    ok = np.isfinite(tables.fuel)
    caps = tables.cap_nodes
    longest: dict[int, np.ndarray] = {}  # per cap node: cummax over speeds of the longest
    fastest: dict[int, np.ndarray] = {}  # ... and of the fastest next speed node
    for c in np.unique(caps[1:]).tolist():
        allowed = ok & (tables.i_next <= c)
        allowed |= ok & ~allowed.any(axis=1, keepdims=True)  # none within the cap: any
        longest[c] = np.maximum.accumulate(np.where(allowed, tables.dist, -np.inf).max(axis=1))
        fastest[c] = np.maximum.accumulate(np.where(allowed, tables.i_next, -1).max(axis=1))
    dx_ref = np.diff(problem.x_ref_m)
    cap = np.zeros(n + 1)
    i = tables.i0
    for s in range(n):
        c = int(caps[s + 1])
        cap[s + 1] = min(max(d_hi[s + 1], 0.0), cap[s] + longest[c][i] - dx_ref[s])
        i = int(fastest[c][i])
    return cap


def solve(problem: BoundProblem, grid: Grid, progress: Progress | None = None) -> BoundSolution:
    """Backward Bellman recursion over the stages, then the forward pass from the initial
    state (d = 0, v0) that picks, at each stage, the control minimising stage cost plus the
    interpolated next value at the actual (off-node) d.

    The forward pass needs every V_{s+1}; instead of storing them all (170 MB at the default
    grid on highway-eval, 8x that at half the steps) the backward pass keeps one every
    ~sqrt(N) stages and the forward pass recomputes each segment from its checkpoint: twice
    the arithmetic, negligible memory. `progress(done, total)` counts both passes' stages."""
    t0 = time.perf_counter()
    p = problem
    tab = StageTables(p, grid)
    n = p.n_stages
    dd = grid.dd_m
    slack = 2.0 + 4.0 * dd  # grid beyond the reach bound: arrivals just past the edge
    top = np.maximum(reachable_cap(p, tab) + slack, 0.0)
    sizes = [_n_nodes(x, dd) for x in top]
    kern = _Kernel(p, grid, tab)
    seg = max(1, int(math.ceil(math.sqrt(n))))
    total = 2 * n
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    # terminal value: the episode ends no slower than the reference (else the optimum would
    # cash in its kinetic energy, ~100 g of fuel at 20 m/s for a 9 t truck), as an exact
    # penalty per m/s short; no further behind it is the corridor's d >= margin_ref
    v_end = min(p.v_end_min_mps, float(tab.v[-1]))
    short = np.maximum(v_end - tab.v - 1e-9, 0.0) * p.penalty_g_per_m * TERMINAL_WEIGHT
    short += kern.speed_penalty(n)
    value = np.repeat(short.astype(np.float32)[:, None], sizes[n], axis=1)  # (speed, d)
    checkpoints = {n: value}
    offset = 0.0
    evaluated = 0
    for s in range(n - 1, -1, -1):
        value = kern.stage(s, sizes[s], value)
        low = float(value.min())
        value -= low
        offset += low
        evaluated += value.shape[1] * kern.work_per_node
        if s % seg == 0:
            checkpoints[s] = value
        tick()
    value0 = offset + float(value[tab.i0, 0])
    fwd = _Forward(p, grid, tab, kern)
    for a in range(0, n, seg):
        b = min(a + seg, n)
        values = {b: checkpoints[b]}
        for s in range(b - 1, a, -1):
            v = kern.stage(s, sizes[s], values[s + 1])
            values[s] = v - v.min()
            tick()
        for s in range(a, b):
            fwd.step(s, values[s + 1])
        tick()  # b - a ticks per segment: 2 n in all
    sol = fwd.solution()
    sol.value_g = value0
    sol.states_x_controls = evaluated
    sol.wall_s = time.perf_counter() - t0
    return sol


class _Kernel:
    """One backward stage for every (control, speed node, d node) at once, float32.

    d' = d_j + shift(i, k) with d_j = j dd, so every node of a (speed, control) pair reads the
    next value function at the same fractional offset: the interpolation is one gather of
    contiguous windows of the (edge-padded) next value row, then a lerp. Speeds go in blocks,
    each with only the controls some speed of the block can realise (at 25 m/s nothing above
    0.8 m/s^2 is), which saves about a third of the work."""

    BLOCK = 24  # speed nodes per block

    def __init__(self, p: BoundProblem, grid: Grid, tab: StageTables) -> None:
        self.p, self.grid, self.tab = p, grid, tab
        f32 = np.float32
        self.fuel = tab.fuel.T[:, :, None].astype(f32)  # (K, nv, 1), inf where infeasible
        self.dist = tab.dist.T  # (K, nv)
        self.i_next = tab.i_next.T  # (K, nv)
        self.a = tab.a.astype(f32)[:, None, None]
        self.v_next = tab.v[tab.i_next].T  # (K, nv)
        self.lam = f32(p.penalty_g_per_m)
        self.lam_e = f32(p.penalty_g_per_m * grid.dt_s**2)
        self.d_lo, self.d_hi = p.d_limits()
        self.dx_ref = np.diff(p.x_ref_m)
        ok = np.isfinite(tab.fuel)  # (nv, K)
        self.blocks: list[tuple[slice, slice]] = []
        for i0 in range(0, tab.nv, self.BLOCK):
            rows = slice(i0, min(i0 + self.BLOCK, tab.nv))
            cols = np.flatnonzero(ok[rows].any(axis=0))
            self.blocks.append((slice(int(cols[0]), int(cols[-1]) + 1), rows))
        self.work_per_node = sum((c.stop - c.start) * (r.stop - r.start)
                                 for c, r in self.blocks)

    def stage(self, s: int, n_nodes: int, value: np.ndarray) -> np.ndarray:
        """V_s on n_nodes d nodes (speed, d), from V_{s+1} (speed, d).

        The corridor penalty is folded into the padded lattice, W(p dd) = V(clip(p dd)) +
        lam viol(p dd): viol is piecewise linear with kinks only at the corridor's edges, so
        the lerp of W is exact except in the one cell per (control, speed) row that holds an
        edge, which gets the exact value afterwards."""
        dd = self.grid.dd_m
        f32 = np.float32
        shift = self.dist - self.dx_ref[s]  # (K, nv)
        q = shift / dd
        m = np.floor(q)
        frac = (q - m).astype(f32)
        m = m.astype(np.int64)
        n_next = value.shape[1]
        pad_lo = max(0, -int(m.min()))
        pad_hi = max(0, int(m.max()) + n_nodes + 1 - n_next) + 1
        padded = np.pad(value, ((0, 0), (pad_lo, pad_hi)), mode="edge")
        x = (np.arange(padded.shape[1]) - pad_lo) * dd
        hi, lo = float(self.d_hi[s + 1]), float(self.d_lo)
        padded += (self.lam * self._viol(x, lo, hi)).astype(f32)[None, :]
        windows = np.lib.stride_tricks.sliding_window_view(padded, n_nodes, axis=1)
        start = m + pad_lo
        kinks = [lo, hi] if lo <= hi else [0.5 * (lo + hi)]
        cells = sorted({int(np.floor(k / dd)) for k in kinks})
        fixes = []
        for c in cells:  # exact penalty in the cell [c dd, (c + 1) dd] that holds an edge
            j = c - m  # (K, nv): the node whose d' lands in that cell
            d_next = c * dd + frac * dd
            lerp = (1 - frac) * self._viol(c * dd, lo, hi) + frac * self._viol((c + 1) * dd,
                                                                             lo, hi)
            delta = (self.lam * (self._viol(d_next, lo, hi) - lerp)).astype(f32)
            fixes.append((j, delta))
        out = np.empty((self.tab.nv, n_nodes), dtype=f32)
        dn = (np.arange(n_nodes) * dd).astype(f32)
        for cs, rs in self.blocks:
            # contiguous (k, v, nd) operands throughout: numpy then runs one long inner loop
            # (on views or (k, v, 1) broadcasts it runs nd-long ones, 2-3x slower)
            nodes, first = self.i_next[cs, rs], start[cs, rs]
            cost = windows[nodes, first + 1]
            lo_val = windows[nodes, first]
            cost -= lo_val
            cost *= np.repeat(frac[cs, rs, None], n_nodes, axis=2)
            cost += lo_val
            cost += np.repeat(self.fuel[cs, rs], n_nodes, axis=2)
            for j, delta in fixes:
                jb = j[cs, rs]
                kk, vv = np.nonzero((jb >= 0) & (jb < n_nodes))
                cost[kk, vv, jb[kk, vv]] += delta[cs, rs][kk, vv]
            if self.p.ecbf_gains is not None:
                d_next = shift.astype(f32)[cs, rs, None] + dn  # (k, v, nd)
                cost += self._ecbf(s, dn, cs, rs, d_next)
            out[rs] = cost.min(axis=0)
        out += self.speed_penalty(s)[:, None]
        return out

    def speed_penalty(self, s: int) -> np.ndarray:
        """Exact penalty (per m/s) on the speed nodes above stage s's speed cap, (nv,)."""
        over = np.maximum(np.arange(self.tab.nv) - self.tab.cap_nodes[s], 0) * self.grid.dv_mps
        return (over * self.lam * TERMINAL_WEIGHT).astype(np.float32)

    @staticmethod
    def _viol(x: np.ndarray | float, lo: float, hi: float) -> np.ndarray:
        """Distance outside [lo, hi] (0 inside)."""
        return np.maximum(np.maximum(np.asarray(x, dtype=float) - hi, lo - np.asarray(x)), 0.0)

    def _ecbf(self, s: int, dn: np.ndarray, cs: slice, rs: slice, d_next: np.ndarray
              ) -> np.ndarray:
        """Penalty on the stage's acceleration beyond the ECBF filter's bound
        a_l + k1 (z - z0) + k2 (v_l - v), at the stage's start plus at its end."""
        p, tab, f32 = self.p, self.tab, np.float32
        k1, k2 = p.ecbf_gains  # type: ignore[misc]
        a_l = p.a_lead_mps2[s]
        base0 = a_l + k1 * (p.gap_ref_m[s] - p.z0_m) + k2 * (p.v_lead_mps[s] - tab.v[rs])
        rhs0 = base0.astype(f32)[:, None] - f32(k1) * dn  # (v, nd)
        out = self.a[cs] - rhs0[None]
        np.maximum(out, 0.0, out=out)
        c1 = a_l + k1 * (p.gap_ref_m[s + 1] - p.z0_m) \
            + k2 * (p.v_lead_mps[s + 1] - self.v_next[cs, rs])
        e = (tab.a[cs, None] - c1).astype(f32)[:, :, None]  # (k, v, 1)
        end = f32(k1) * d_next
        end += e
        np.maximum(end, 0.0, out=end)
        out += end
        out *= self.lam_e
        return out


class _Forward:
    """The optimum's trajectory from (d = 0, v0): at each stage the control with the
    least stage cost + penalties + V_{s+1} interpolated at the actual d (float64)."""

    def __init__(self, p: BoundProblem, grid: Grid, tab: StageTables, kern: _Kernel) -> None:
        self.p, self.grid, self.tab = p, grid, tab
        n = p.n_stages
        self.d = np.zeros(n + 1)
        self.iv = np.zeros(n + 1, dtype=np.int64)
        self.iv[0] = tab.i0
        self.acc, self.fuel = np.zeros(n), np.zeros(n)
        self.gear = np.zeros((n, tab.gear.shape[2]), dtype=np.int64)  # per gear period
        self.dx_ref = kern.dx_ref
        self.d_lo, self.d_hi = kern.d_lo, kern.d_hi
        self.ecbf = 0.0

    def _ecbf_rhs(self, s: int, z: np.ndarray, v_l: float, v_h: np.ndarray) -> np.ndarray:
        k1, k2 = self.p.ecbf_gains  # type: ignore[misc]
        return self.p.a_lead_mps2[s] + k1 * (z - self.p.z0_m) + k2 * (v_l - v_h)

    def step(self, s: int, value_next: np.ndarray) -> None:
        """Take stage s's best control from the current state, given V_{s+1}."""
        p, tab, dd = self.p, self.tab, self.grid.dd_m
        i, d = int(self.iv[s]), float(self.d[s])
        d_next = d + tab.dist[i] - self.dx_ref[s]  # (K,)
        cols = tab.i_next[i]
        n_next = value_next.shape[1]
        q = np.clip(d_next, 0.0, (n_next - 1) * dd) / dd
        j = np.minimum(q.astype(np.int64), max(n_next - 2, 0))
        f = q - j
        v0 = value_next[cols, j].astype(float)
        v1 = value_next[cols, np.minimum(j + 1, n_next - 1)].astype(float)
        viol = np.maximum(np.maximum(d_next - self.d_hi[s + 1], self.d_lo - d_next), 0.0)
        cost = tab.fuel[i] + v0 + f * (v1 - v0) + p.penalty_g_per_m * viol
        if p.ecbf_gains is not None:
            e0 = tab.a - self._ecbf_rhs(s, p.gap_ref_m[s] - d, p.v_lead_mps[s], tab.v[i])
            e1 = tab.a - self._ecbf_rhs(s, p.gap_ref_m[s + 1] - d_next, p.v_lead_mps[s + 1],
                                        tab.v[cols])
            e = np.maximum(e0, 0.0) + np.maximum(e1, 0.0)
            cost = cost + p.penalty_g_per_m * self.grid.dt_s**2 * e
        c = int(np.argmin(cost))
        if not np.isfinite(cost[c]):
            raise ConfigError(f"the DP found no feasible control at t = {p.time_s[s]:g} s")
        if p.ecbf_gains is not None:
            self.ecbf = max(self.ecbf, float(max(e0[c], e1[c])))
        self.acc[s], self.fuel[s], self.gear[s] = tab.a[c], tab.fuel[i, c], tab.gear[i, c]
        self.d[s + 1] = d_next[c]
        self.iv[s + 1] = cols[c]

    def solution(self) -> BoundSolution:
        """The trajectory so far as a BoundSolution."""
        p, d = self.p, self.d
        corr = float(np.max(np.maximum(np.maximum(d - self.d_hi, self.d_lo - d), 0.0)))
        return BoundSolution(self.grid, p.time_s.copy(), d.copy(), self.tab.v[self.iv],
                             p.x_ref_m + d, p.gap_ref_m - d, self.acc, self.gear, self.fuel,
                             math.nan, corr, self.ecbf, 0, 0.0)
