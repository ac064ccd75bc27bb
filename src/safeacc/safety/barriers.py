"""Barrier filters on the wheel torque (SPEC 5): the maths, on the truck model only.

Every barrier turns its safety condition into one upper bound on the traction torque T_t, so the
one-variable QP of the paper's equation (16),

    min 0.5 (T_t - T_a)^2   s.t.  T_t <= bound,  T_min <= T_t <= T_max,

has the exact solution `clip(T_a, T_min, min(bound, T_max))`; when `bound < T_min` it is
infeasible and the filter applies T_min (full braking). Everything is batch-first like the
truck model: every field of a `FollowState` may be an array.

* ``"ecbf"`` (the paper, default): h = z - z0, h' = v_l - v_h,
  mu = h'' = a_l + F_r/m_eq - T_t/(m_eq r_w) >= -k1 h - k2 h', i.e.
  T_t <= r_w (m_eq (a_l + k1 h + k2 h') + F_r), with the truck model's own m_eq and F_r, imposed
  at each 0.1 s sample as the paper writes it. With `step_guard=True` (default) the bound is
  also capped by the one-step condition z(k+1) >= z0 + margin on the env's exact semi-implicit
  Euler update (the continuous condition alone lets the gap shrink by up to 0.5 a dt^2 a step).
* ``"stopping"`` (`safeacc.safety.stopping`): a stopping-distance barrier that holds where the
  paper's ECBF cannot (a lead that out-brakes the truck).

A filter fails safe: a state with a non-finite or impossible field (outside the admissible
ranges of `BarrierFilter.admissible`) gets the strongest braking torque its admissible worst
case allows, reported infeasible and intervened, whatever was proposed; the other rows of a
batch are computed exactly as if it were not there.

`docs/safety.md` has the choices and the measured numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.constants import DT_SIM_S, K1, K2, STEP_GUARD_MARGIN_M, Z0_M
from safeacc.errors import ConfigError
from safeacc.safety.admissible import all_admissible, engine_brake_floor, field_checks
from safeacc.truck import ArrayLike, G, TruckModel

BARRIERS = ("ecbf", "stopping")
INTERVENTION_TOL_NM = 1e-3  # |applied - clip(proposed)| above this counts as an intervention


# plausibility cap of the ECBF gains (1/s^2, 1/s; the SPEC's are 0.2 and 5, the gain search's
# grid tops at 2 and 10): k1 = 1e300 was accepted, and the filter then never intervened (k1 h
# dwarfs any deceleration), so a user silently had no filter
ECBF_GAIN_MAX = 100.0


@dataclass(frozen=True)
class FollowState:
    """What a safety filter reads at one physics step: the host truck and the lead it follows.

    Fields are floats or arrays that broadcast (batch-first); `gap_m` is bumper to bumper and
    `lead_accel_mps2` is the lead's acceleration over the coming physics step."""

    gap_m: ArrayLike
    v_host_mps: ArrayLike
    v_lead_mps: ArrayLike
    lead_accel_mps2: ArrayLike
    mass_kg: ArrayLike
    grade: ArrayLike
    gear: ArrayLike
    dt_s: float = DT_SIM_S


@dataclass(frozen=True)
class FilterResult:
    """One filter evaluation (arrays, batch-first): the QP's answer and what it was made of.

    `h` is the barrier value (z - z0 for the ECBF, h_s for the stopping barrier); `bound` the
    barrier's upper bound on T_t (N m, -inf when no torque can satisfy it); `feasible` says the
    bound lies at or above T_min; `intervened` that the applied torque differs from the proposal
    clipped to the actuator limits (or the proposal was NaN/inf). `state` is the input: the
    result is the complete record of one physics step."""

    applied_nm: np.ndarray
    proposed_nm: np.ndarray
    bound_nm: np.ndarray
    t_min_nm: np.ndarray
    t_max_nm: np.ndarray
    h: np.ndarray
    feasible: np.ndarray
    intervened: np.ndarray
    state: FollowState | None = None


def _number(value: Any, what: str) -> float:
    """A filter setting as a float (ConfigError naming it when it is not a number)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {value!r}") from None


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


def mu(truck: TruckModel, state: FollowState, torque: ArrayLike) -> np.ndarray:
    """The ECBF's virtual input mu = h'' = a_l + F_r/m_eq - T_t/(m_eq r_w) (SPEC 5)."""
    m_eq = truck.equivalent_mass(state.v_host_mps, state.gear, state.mass_kg)
    f_r = truck.resistance(state.v_host_mps, state.mass_kg, state.grade)
    return (np.asarray(state.lead_accel_mps2, dtype=float) + f_r / m_eq
            - np.asarray(torque, dtype=float) / (m_eq * truck.r_w))


def speed_to_torque(truck: TruckModel, state: FollowState, v_next: ArrayLike) -> np.ndarray:
    """Largest T_t with max(0, v + a(T) dt) <= v_next (v_next >= 0): r_w (m_eq a + F_r)."""
    dt = float(state.dt_s)
    v_h = np.asarray(state.v_host_mps, dtype=float)
    m_eq = truck.equivalent_mass(v_h, state.gear, state.mass_kg)
    f_r = truck.resistance(v_h, state.mass_kg, state.grade)
    return truck.r_w * (m_eq * (np.asarray(v_next, dtype=float) - v_h) / dt + f_r)


def step_gap_bound(truck: TruckModel, state: FollowState, z0: float, margin: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-step guard z(k+1) >= z0 + margin on the env's semi-implicit Euler step: returns
    (torque bound, largest next host speed V_g, whether V_g >= 0)."""
    dt = float(state.dt_s)
    _, d_l = lead_step(state.v_lead_mps, state.lead_accel_mps2, dt)
    v_g = (np.asarray(state.gap_m, dtype=float) + d_l - z0 - margin) / dt
    return speed_to_torque(truck, state, v_g), v_g, v_g >= 0.0




class BarrierFilter:
    """Common part of the torque filters: limits, the QP's clip, intervention flags.

    Subclasses implement `torque_bound(state) -> (bound, h, ok)` and `settings()`. A filter is
    a callable `(state, proposed) -> FilterResult`, which is what the env calls at every
    physics step."""

    name = "barrier"

    def __init__(self, truck: TruckModel | None = None, z0_m: float = Z0_M) -> None:
        z0_m = _number(z0_m, "z0")
        if not (np.isfinite(z0_m) and z0_m >= 0):
            raise ConfigError(f"z0 must be a finite number >= 0, got {z0_m}")
        self.truck = truck if truck is not None else TruckModel()
        self.z0 = float(z0_m)
        self.mass_range_kg = self.truck.p.plausible_mass_kg
        self._engine_brake_floor = engine_brake_floor(self.truck)

    def admissible(self, state: FollowState) -> np.ndarray:
        """True where every field of `state` is finite and inside the filter's admissible
        ranges (`safeacc.safety.admissible`)."""
        return field_checks(state, self.mass_range_kg, self.truck.p.n_gears)[0]

    def _sanitised(self, state: FollowState) -> tuple[FollowState, np.ndarray, np.ndarray]:
        """(state with every bad field replaced by a harmless admissible value, the
        admissible mask, the strongest braking torque per row): admissible rows keep their
        values exactly. The braking torque is T_min at the row's own speed, gear and mass
        where those are admissible and the gear is one the box holds at that speed, else the
        strongest over what they may be (the heaviest plausible mass, the strongest engine
        braking over every speed and valid gear)."""
        ok, f = field_checks(state, self.mass_range_kg, self.truck.p.n_gears)
        heavy = self.mass_range_kg[1]
        v_h = np.where(f["v_host"], f["v_host_val"], 0.0)
        gear = np.where(f["gear"], f["gear_val"], 1.0).astype(np.int64)
        mass = np.where(f["mass"], f["mass_val"], heavy)
        safe = FollowState(np.where(f["gap"], f["gap_val"], self.z0 + 100.0), v_h,
                           np.where(f["v_lead"], f["v_lead_val"], 0.0),
                           np.where(f["accel"], f["accel_val"], 0.0), mass,
                           np.where(f["grade"], f["grade_val"], 0.0), gear,
                           state.dt_s if f["dt"] else DT_SIM_S)
        t_min, _ = self.truck.traction_limits(v_h, gear, mass)
        service = self.truck.p.service_brake_max_decel_g * mass * G * self.truck.r_w
        # a gear the box cannot hold at this speed (gear 1 at 76 m/s: ~74 000 rpm) has no
        # meaningful T_min (the accessory and driveline models extrapolate to -1e6 N m there)
        lo, hi = self.truck.valid_gear_range(v_h)
        held = (gear >= lo) & (gear <= hi)
        strongest = np.where(f["v_host"] & f["gear"] & held, t_min,
                             self._engine_brake_floor - service)
        return safe, ok, strongest

    def torque_bound(self, state: FollowState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(upper bound on T_t [N m], barrier value h, barrier-side feasibility)."""
        raise NotImplementedError

    def settings(self) -> dict[str, Any]:
        """The barrier's name and parameters as plain values (recorded with a training run)."""
        return {"barrier": self.name, "z0_m": self.z0}

    def __call__(self, state: FollowState, proposed: ArrayLike) -> FilterResult:
        """Project `proposed` wheel torque(s) onto the safe set for `state` (batched). Rows
        whose state is not admissible get full braking (`_sanitised`), infeasible, intervened."""
        p = np.asarray(proposed, dtype=float)
        if all_admissible(state, self.mass_range_kg, self.truck.p.n_gears):
            return self._project(state, p, state)
        safe, good, strongest = self._sanitised(state)
        r = self._project(safe, p, state)
        bad = ~good
        shape = np.shape(r.applied_nm)
        return FilterResult(
            np.where(bad, strongest, r.applied_nm), p, np.where(bad, -np.inf, r.bound_nm),
            np.where(bad, strongest, r.t_min_nm), np.broadcast_to(r.t_max_nm, shape).copy(),
            np.where(bad, -np.inf, r.h), np.where(bad, False, r.feasible),
            np.where(bad, True, r.intervened), state)

    def _project(self, state: FollowState, p: np.ndarray, record: FollowState) -> FilterResult:
        """The QP on an admissible state (`record` is the state as given, kept in the result)."""
        t_min, t_max = self.truck.traction_limits(state.v_host_mps, state.gear, state.mass_kg)
        bound, h, ok = self.torque_bound(state)
        feasible = ok & (bound >= t_min)
        applied = solve_qp(p, bound, t_min, t_max, feasible)
        finite = np.isfinite(p)
        plant = np.minimum(np.maximum(p, t_min), t_max)  # NaN stays NaN: no warning
        changed = np.abs(applied - plant) > INTERVENTION_TOL_NM
        intervened = ~finite | changed
        return FilterResult(applied, p, bound, t_min, t_max, h, feasible, intervened, record)

    def safe_torque(self, state: FollowState, proposed: ArrayLike) -> np.ndarray:
        """Only the applied torque (batched)."""
        return self(state, proposed).applied_nm


class ECBFFilter(BarrierFilter):
    """The paper's exponential CBF: mu >= -k1 (z - z0) - k2 (v_l - v_h), exact model m_eq, F_r.

    k1, k2 may be arrays (broadcast against the state) so a gain grid runs in one call."""

    name = "ecbf"

    def __init__(self, truck: TruckModel | None = None, z0_m: float = Z0_M,
                 k1: ArrayLike = K1, k2: ArrayLike = K2, step_guard: bool = True,
                 margin_m: float = STEP_GUARD_MARGIN_M) -> None:
        super().__init__(truck, z0_m)
        margin_m = _number(margin_m, "margin")
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise ConfigError(f"margin must be a finite number >= 0, got {margin_m}")
        if not (isinstance(step_guard, (bool, np.bool_)) or step_guard in (0, 1)):
            raise ConfigError(f"step_guard must be true or false (1 or 0), got {step_guard!r}")
        self.step_guard = bool(step_guard)
        self.margin = float(margin_m)
        try:
            k1a, k2a = np.asarray(k1, dtype=float), np.asarray(k2, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"ECBF gains must be numbers, got k1={k1!r}, k2={k2!r}") from None
        if not (np.all(np.isfinite(k1a)) and np.all(np.isfinite(k2a))
                and np.all(k1a > 0) and np.all(k2a > 0)):
            raise ConfigError(f"ECBF gains must be finite and > 0, got k1={k1}, k2={k2}")
        if np.any(k1a > ECBF_GAIN_MAX) or np.any(k2a > ECBF_GAIN_MAX):
            raise ConfigError(f"ECBF gains must be <= {ECBF_GAIN_MAX:g} (implausible beyond: "
                              f"k1 = 1e300 turned the filter off), got k1={k1}, k2={k2}")
        self.k1 = k1a if k1a.ndim else float(k1a)
        self.k2 = k2a if k2a.ndim else float(k2a)

    def settings(self) -> dict[str, Any]:
        k1 = self.k1.tolist() if isinstance(self.k1, np.ndarray) else self.k1
        k2 = self.k2.tolist() if isinstance(self.k2, np.ndarray) else self.k2
        return {**super().settings(), "k1": k1, "k2": k2, "step_guard": self.step_guard,
                "margin_m": self.margin}

    def mu(self, state: FollowState, torque: ArrayLike) -> np.ndarray:
        """Virtual input mu = h'' for a torque (see `mu`)."""
        return mu(self.truck, state, torque)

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


class StepTally:
    """Sums of the filter's per-physics-step results over one agent step (live rows only:
    physics steps after a row's collision do not count)."""

    def __init__(self, n: int) -> None:
        self.steps = 0
        self.proposed = np.zeros(n)
        self.applied_sum = np.zeros(n)
        self.live = np.zeros(n, dtype=np.int64)
        self.interventions = np.zeros(n, dtype=np.int64)
        self.infeasible = np.zeros(n, dtype=np.int64)
        self.h = np.full(n, np.inf)
        self.bound = np.full(n, np.nan)

    def add(self, r: FilterResult, alive: np.ndarray) -> None:
        n = len(alive)
        if self.steps == 0:
            self.proposed = np.broadcast_to(r.proposed_nm, (n,)).copy()
        self.steps += 1
        self.applied_sum += np.where(alive, r.applied_nm, 0.0)
        self.live += alive
        self.interventions += alive & r.intervened
        self.infeasible += alive & ~r.feasible
        self.h = np.where(alive, np.minimum(self.h, r.h), self.h)
        self.bound = np.where(alive, r.bound_nm, self.bound)

    def summary(self, barrier: str, torque_to_action: Callable[[np.ndarray], np.ndarray]
                ) -> dict[str, Any]:
        """The env's info["safety"]: arrays (n,) (the scalar env unpacks them)."""
        applied = self.applied_sum / np.maximum(self.live, 1)
        return {"barrier": barrier, "proposed_torque_nm": self.proposed,
                "applied_torque_nm": applied, "intervened": self.interventions > 0,
                "interventions": self.interventions, "infeasible": self.infeasible,
                "h": self.h, "bound_nm": self.bound, "feasible": self.infeasible == 0,
                "applied_action": torque_to_action(applied), "physics_steps": self.live}


def make_filter(barrier: str = "ecbf", truck: TruckModel | None = None, z0_m: float = Z0_M,
                k1: ArrayLike = K1, k2: ArrayLike = K2, **kwargs: Any) -> BarrierFilter:
    """A filter by barrier name; `kwargs` go to the barrier (ECBF: step_guard, margin_m;
    stopping: alpha, lead_decel_mps2, margin_m, ...)."""
    if barrier == "ecbf":
        bad = set(kwargs) - {"step_guard", "margin_m"}
        if bad:
            raise ConfigError(f"ecbf barrier takes no options {sorted(bad)}")
        return ECBFFilter(truck, z0_m, k1, k2, **kwargs)
    if barrier == "stopping":
        from safeacc.safety.stopping import StoppingFilter

        return StoppingFilter(truck, z0_m, **kwargs)
    raise ConfigError(f"unknown barrier '{barrier}' (known: {', '.join(BARRIERS)})")


def build_filter(spec: Any, truck: TruckModel, z0_m: float) -> BarrierFilter | None:
    """A filter from an env's `filter` argument: None / "none", a barrier name, a mapping of
    make_filter's arguments ({"barrier": "ecbf", "k1": 0.3, ...}), or a BarrierFilter."""
    if spec is None or spec == "none":
        return None
    if isinstance(spec, BarrierFilter):
        return spec
    if isinstance(spec, str):
        return make_filter(spec, truck, z0_m)
    if isinstance(spec, dict):
        kw = dict(spec)
        name = kw.pop("barrier", "ecbf")
        kw.setdefault("z0_m", z0_m)
        try:
            return make_filter(name, truck, **kw)
        except TypeError as exc:
            raise ConfigError(f"filter {spec}: {exc}") from None
    raise ConfigError(f"filter must be a barrier name, a dict of settings or a BarrierFilter, "
                      f"got {type(spec).__name__}")
