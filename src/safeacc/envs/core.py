"""The paper's ACC Markov decision process (SPEC sections 3-4), batched: `ACCBatch`.

A truck follows a lead vehicle that replays a drive cycle. Every agent step (0.5 s) the agent
proposes a wheel torque and a gear change; the physics runs in 0.1 s steps, and at each of them
the env's safety filter (SPEC 5, `filter=`) may replace the proposed torque.

`ACCBatch` is the one implementation of dynamics, observation and reward, for n episodes in
lockstep; `TruckACCEnv` (`envs.acc`) is its Gymnasium face for one episode, `TruckACCVecEnv`
(`envs.vector`) for n.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from safeacc.constants import (
    AGENT_PERIOD_MAX_S,
    AGENT_PERIOD_S,
    DT_SIM_S,
    FILTER_DT_MAX_S,
    FILTER_DT_MIN_S,
    GEAR_DWELL_MAX_S,
    GRADE_MAX,
    SENSOR_RANGE_M,
    SENSOR_RANGE_MAX_M,
    Z0_M,
    Z0_MAX_M,
)
from safeacc.cycles import CycleBatch, DriveCycle, check_cycle, load_cycle
from safeacc.envs.actions import TorqueMap, economy_actions, fixed_ranges, gear_change
from safeacc.envs.observation import (  # noqa: F401  (re-exported: the env's spaces live here)
    GRADE_SCALE,
    OBS_KEYS,
    OBSERVATION_SPACE,
    V_SCALE,
    check_extras,
    decode,
    observe,
)
from safeacc.envs.reward import Reward, StepQuantities, make_reward
from safeacc.envs.scenarios import (
    INITIAL_CLOSING_TIME_S,
    Scenario,
    check_number,
    check_range,
    check_scenario,
    draw,
)
from safeacc.errors import ConfigError
from safeacc.safety.barriers import (
    BarrierFilter,
    FilterResult,
    FollowState,
    StepTally,
    build_filter,
)
from safeacc.truck import TruckModel, load_truck

TorqueFilter = Callable[[FollowState, Any], Any]

def action_space() -> spaces.Box:
    """The Box(2) action (torque, gear change) in [-1, 1]: a new one per env, seeded alone."""
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


ACTION_SPACE = action_space()  # a reference copy (shape, bounds); each env holds its own
# keyword arguments of ACCBatch (the rest of an env's keywords override scenario fields)
CORE_KEYS = ("reward", "reward_weights", "filter", "z0_m", "sensor_range_m", "dt_sim_s",
             "agent_period_s", "truck", "action_map", "gear_dwell_s", "shift", "obs_extras")
SHIFT_MODES = ("agent", "economy")  # who picks the gear: the agent, or the economy gearbox


class ACCBatch:
    """n follow episodes stepped in lockstep: dynamics, observation and reward of the MDP.

    All state lives in arrays of shape (n,); rows are reset independently. `filter` is the
    safety layer: None, a barrier name ("ecbf", "stopping"), a dict of `make_filter`
    arguments or a `BarrierFilter`; `torque_filter` is the hook it is installed in (any
    callable (FollowState, proposed) -> applied torque or FilterResult). `gear_dwell_s` > 0
    refuses the agent's downshifts for that long after an upshift; `shift="economy"` lets
    the gearbox pick the gear for the agent's torque (`safeacc.shifting`; docs/physics.md);
    `obs_extras` appends SPEC 4's optional features to the observation (`envs.observation`)."""

    def __init__(self, n: int, scenario: Scenario, *, reward: str = "paper",
                 reward_weights: Mapping[str, float] | None = None, filter: Any = None,
                 z0_m: float = Z0_M, sensor_range_m: float = SENSOR_RANGE_M,
                 dt_sim_s: float = DT_SIM_S, agent_period_s: float = AGENT_PERIOD_S,
                 truck: str = "clemson_amt", action_map: str = "truck",
                 gear_dwell_s: float = 0.0, shift: str = "agent",
                 obs_extras: Sequence[str] = ()) -> None:
        sc = scenario
        self.truck_name = str(truck)
        self.truck = TruckModel(load_truck(truck))
        check_scenario(sc, self.truck)
        check_number(z0_m, "z0_m", 0.0, Z0_MAX_M, " m")
        check_range(sensor_range_m, "sensor_range_m", 0.0, SENSOR_RANGE_MAX_M, " m")
        check_number(dt_sim_s, "dt_sim_s", FILTER_DT_MIN_S, FILTER_DT_MAX_S, " s")
        check_range(agent_period_s, "agent_period_s", 0.0, AGENT_PERIOD_MAX_S, " s")
        self.gear_dwell = check_number(gear_dwell_s, "gear_dwell_s", 0.0, GEAR_DWELL_MAX_S, " s")
        if shift not in SHIFT_MODES:
            raise ConfigError(f"shift must be one of {', '.join(SHIFT_MODES)}, got {shift!r}")
        if shift == "economy" and self.gear_dwell:
            raise ConfigError("gear_dwell_s is for the agent's shifts: not with shift='economy'")
        self.shift = shift
        self.obs_extras = check_extras(obs_extras)
        n_sub = agent_period_s / dt_sim_s
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ConfigError("agent_period_s must be a positive multiple of dt_sim_s")
        self.n, self.scenario = int(n), sc
        self.reward: Reward = make_reward(reward, reward_weights)
        self.z0, self.z_sr, self.dt = float(z0_m), float(sensor_range_m), float(dt_sim_s)
        self.n_sub = int(round(n_sub))
        self.base_cycle: DriveCycle = check_cycle(load_cycle(sc.cycle))
        self.lead = CycleBatch(self.base_cycle, self.n)
        self.torque_filter: TorqueFilter | None = build_filter(filter, self.truck, self.z0)
        self.step_results: list[FilterResult] = []  # the filter's records of the last step

        p = self.truck.p
        self.mass_centre = 0.5 * (p.mass_range_kg[0] + p.mass_range_kg[1])
        self.mass_scale = 0.5 * (p.mass_range_kg[1] - p.mass_range_kg[0])
        self.gear_centre = 0.5 * (1 + p.n_gears)
        self.gear_scale = 0.5 * (p.n_gears - 1)
        m_hi = max(sc.mass_kg) if isinstance(sc.mass_kg, tuple) else sc.mass_kg
        self.traction_range_nm, self.brake_range_nm = fixed_ranges(
            self.truck, max(m_hi, p.mass_range_kg[1]))
        self.torque_map = TorqueMap(action_map, self.truck, self.traction_range_nm,
                                    self.brake_range_nm)

        z = np.zeros(self.n)
        self.t, self.x_host, self.v, self.mass, self.lead_offset = (z.copy() for _ in range(5))
        self.gear = np.ones(self.n, dtype=np.int64)
        self.prev_engine_torque = np.full(self.n, np.nan)
        self.since_upshift_s = np.full(self.n, np.inf)  # for gear_dwell_s
        self.since_shift_s = np.full(self.n, np.inf)  # the economy gearbox's clocks
        self.last_shift = np.zeros(self.n, dtype=np.int64)

    @property
    def barrier(self) -> BarrierFilter | None:
        """The installed filter if it is a barrier filter (None for none or a custom hook)."""
        f = self.torque_filter
        return f if isinstance(f, BarrierFilter) else None

    def settings(self) -> dict[str, Any]:
        """The env's configuration as plain values: reward, scenario, filter, truck, timing."""
        f = self.torque_filter
        return {"reward": self.reward.to_dict(), "scenario": self.scenario.to_dict(),
                "filter": (None if f is None else f.settings() if isinstance(f, BarrierFilter)
                           else {"barrier": f"custom:{type(f).__qualname__}"}),
                "truck": {"name": self.truck_name, "sha256": self.truck.p.sha256},
                "z0_m": self.z0, "sensor_range_m": self.z_sr, "dt_sim_s": self.dt,
                "agent_period_s": self.n_sub * self.dt, "action_map": self.torque_map.kind,
                # only when set: the records of envs without a dwell stay as they were
                **({"gear_dwell_s": self.gear_dwell} if self.gear_dwell else {}),
                **({"shift": self.shift} if self.shift != "agent" else {}),
                **({"obs_extras": list(self.obs_extras)} if self.obs_extras else {})}

    # ------------------------------------------------------------------ action mapping
    def map_state(self) -> tuple[np.ndarray, ...]:
        """(v, gear, mass, grade, accel_ref): the state the torque action maps in, per row."""
        z = self.gap()
        ref = self.torque_map.reference(self.v, self.lead.speed(self.t) - self.v, z,
                                        z <= self.z_sr, self.scenario.v_set_mps, self.z0)
        return self.v, self.gear, self.mass, self.grade_at(self.x_host), ref

    def action_to_torque(self, a: float | np.ndarray) -> np.ndarray:
        """Normalised torque action -> wheel torque [N m] in every row's current state."""
        return self.torque_map.torque(a, *self.map_state())

    def torque_to_action(self, torque: float | np.ndarray) -> np.ndarray:
        """Inverse of `action_to_torque`, clipped to [-1, 1]."""
        return self.torque_map.action(torque, *self.map_state())

    def gear_mask(self) -> np.ndarray:
        """(n, 3) bools: which gear changes (down, hold, up) the gearbox would carry out now;
        a refused one (below gear 1, above the top gear, out of the engine's speed range at
        the current speed, or a downshift within gear_dwell_s of an upshift) would be turned
        into another. With shift="economy" only "hold": the gearbox shifts."""
        if self.shift == "economy":
            return np.arange(3)[None, :].repeat(self.n, axis=0) == 1
        lo, hi = self.truck.valid_gear_range(self.v)
        down = (self.gear - 1 >= lo) & ~self._dwelling()
        return np.stack([down, np.ones(self.n, dtype=bool), self.gear + 1 <= hi], axis=-1)

    def _dwelling(self) -> np.ndarray:
        """Rows whose last upshift is less than gear_dwell_s ago: a downshift is refused."""
        return self.since_upshift_s < self.gear_dwell - 1e-9

    def decode_observation(self, obs: np.ndarray) -> dict[str, Any]:
        """Physical values behind one observation (what a model-based controller reads)."""
        return decode(self, obs)

    # ------------------------------------------------------------------ state
    def grade_at(self, x: np.ndarray) -> np.ndarray:
        g = self.scenario.grade
        if callable(g):
            out = np.array([float(g(float(xi))) for xi in np.atleast_1d(x)])
            bad = ~(np.abs(out) <= GRADE_MAX)  # NaN too
            if bad.any():
                k, xs = int(np.argmax(bad)), np.atleast_1d(x)
                raise ConfigError(f"the grade callable gave {out[k]:g} at x = {float(xs[k]):g} "
                                  f"m: |grade| must be <= {GRADE_MAX:g}")
            return out
        return np.full(np.shape(x), float(g))

    def gap(self) -> np.ndarray:
        return self.lead_offset + self.lead.position(self.t) - self.x_host

    def reset_row(self, row: int, rng: np.random.Generator) -> None:
        """Start episode `row` afresh: noisy lead copy, mass and initial gap drawn from rng."""
        sc = self.scenario
        if sc.lead_noise_std_mps > 0:
            self.lead.set_row(row, self.base_cycle.with_noise(rng, sc.lead_noise_std_mps))
        self.t[row] = self.x_host[row] = self.v[row] = 0.0
        self.gear[row] = 1
        self.mass[row] = draw(sc.mass_kg, rng)
        self.lead_offset[row] = draw(sc.initial_gap_m, rng)
        self.prev_engine_torque[row] = np.nan
        self.since_upshift_s[row] = self.since_shift_s[row] = np.inf
        self.last_shift[row] = 0
        if sc.initial_speed_mps != 0.0:  # drawn only then: standstill starts keep their streams
            v_lead0 = float(self.lead.speed(self.t)[row])
            v_cap = v_lead0 + max(self.gap()[row] - self.z0, 0.0) / INITIAL_CLOSING_TIME_S
            self.v[row] = min(draw(sc.initial_speed_mps, rng), v_cap)
            lo, hi = self.truck.valid_gear_range(self.v[row : row + 1])
            self.gear[row] = int(rng.integers(lo[0], hi[0] + 1))

    STATE_KEYS = ("t", "x_host", "v", "mass", "lead_offset", "gear", "prev_engine_torque",
                  "since_upshift_s", "since_shift_s", "last_shift")

    def state_dict(self) -> dict[str, np.ndarray]:
        """Every row's state and lead trace (noise included): what a resumed run continues."""
        out = {k: getattr(self, k).copy() for k in self.STATE_KEYS}
        out.update(lead_speed=self.lead.speed_mps.copy(), lead_dist=self.lead._dist.copy(),
                   lead_slope=self.lead._slope.copy())
        return out

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore `state_dict` (same n and cycle; ConfigError otherwise)."""
        want = {**{k: getattr(self, k).shape for k in self.STATE_KEYS},
                "lead_speed": self.lead.speed_mps.shape, "lead_dist": self.lead._dist.shape,
                "lead_slope": self.lead._slope.shape}
        # states saved before gear_dwell_s / shift: no shift to wait on
        state = {"since_upshift_s": np.full(self.n, np.inf), "since_shift_s": np.full(
            self.n, np.inf), "last_shift": np.zeros(self.n, dtype=np.int64), **state}
        for k, shape in want.items():
            if k not in state or tuple(np.shape(state[k])) != shape:
                raise ConfigError(f"env state: '{k}' missing or not of shape {shape}")
        for k in self.STATE_KEYS:
            getattr(self, k)[:] = state[k]
        self.lead.speed_mps[:] = state["lead_speed"]
        self.lead._dist[:] = state["lead_dist"]
        self.lead._slope[:] = state["lead_slope"]

    def row_cycle(self, row: int) -> DriveCycle:
        """The lead trace of one row as a DriveCycle (noisy copy included)."""
        return DriveCycle(self.base_cycle.name, self.lead.time_s, self.lead.speed_mps[row])

    def observe(self) -> np.ndarray:
        """(n, obs_dim) observations of every row (`envs.observation`)."""
        return observe(self)

    # ------------------------------------------------------------------ one agent step
    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]
             ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every row one agent period; returns (reward, collision, info arrays).

        `actions` is (n, 2); a non-finite torque is passed to the torque filter as it is (the
        filter must make it safe), a non-finite gear change means no change."""
        tm, sc, n = self.truck, self.scenario, self.n
        a = np.asarray(actions, dtype=float).reshape(n, 2)
        gear0 = self.gear.copy()
        *_, grade0, ref = self.map_state()
        if self.shift == "economy":
            a = economy_actions(self.torque_map, a, self.v, self.gear, self.mass, grade0,
                                self.since_shift_s, self.last_shift, ref)
        change = gear_change(np.where(np.isfinite(a[:, 1]), a[:, 1], 0.0))
        dwelling = (change < 0) & self._dwelling()
        gear, overridden = tm.resolve_gear(self.v, self.gear + np.where(dwelling, 0, change))
        overridden |= dwelling
        self.gear = gear
        # the torque action maps in the state the step starts from, in the gear it runs in
        start = (self.v.copy(), gear.copy(), self.mass.copy(), grade0, ref)
        finite = np.isfinite(a[:, 0])
        proposed = np.where(finite, self.torque_map.torque(np.where(finite, a[:, 0], 0.0),
                                                           *start), a[:, 0])

        fuel_g, dist, torque_sum, te_sum, e_trac, e_brake = (np.zeros(n) for _ in range(6))
        violations, inrange_steps, n_done = (np.zeros(n, dtype=np.int64) for _ in range(3))
        inrange_sum = np.zeros(n)
        min_gap = np.full(n, np.inf)
        alive = np.ones(n, dtype=bool)
        safety = StepTally(n) if self.torque_filter is not None else None
        self.step_results = []
        for _ in range(self.n_sub):
            gear, over = tm.resolve_gear(self.v, self.gear)  # speed may leave the gear's range
            self.gear = np.where(alive, gear, self.gear)
            overridden |= over & alive
            grade = self.grade_at(self.x_host)
            torque = proposed
            if safety is not None and self.torque_filter is not None:  # both or neither
                state = FollowState(self.gap(), self.v, self.lead.speed(self.t),
                                    self.lead.acceleration(self.t), self.mass, grade,
                                    self.gear, self.dt)
                out = self.torque_filter(state, proposed)
                if isinstance(out, FilterResult):
                    safety.add(out, alive)
                    self.step_results.append(out)
                    out = out.applied_nm
                torque = np.broadcast_to(np.asarray(out, dtype=float), (n,))
                if not np.all(np.isfinite(torque[alive])):
                    raise ConfigError("torque filter returned a non-finite torque")
            v_next, dx, op = tm.step(self.v, self.gear, self.mass, grade, torque, self.dt)
            self.v = np.where(alive, v_next, self.v)
            dx = np.where(alive, dx, 0.0)
            self.x_host = self.x_host + dx
            self.t = np.where(alive, self.t + self.dt, self.t)
            n_done += alive
            fuel_g += np.where(alive, op.fuel_rate_g_s * self.dt, 0.0)
            dist += dx
            torque_sum += np.where(alive, op.traction_torque_nm, 0.0)
            work = op.traction_torque_nm / tm.r_w * dx  # wheel work over the sub-step [J]
            e_trac += np.maximum(work, 0.0)
            e_brake += np.maximum(-work, 0.0)
            te_sum += np.where(alive, op.engine_torque_nm, 0.0)
            z = self.gap()
            min_gap = np.where(alive, np.minimum(min_gap, z), min_gap)
            violations += alive & (z < self.z0)
            inrange = alive & (z <= self.z_sr)
            inrange_sum += np.where(inrange, z, 0.0)
            inrange_steps += inrange
            alive &= z > 0.0  # a collision ends the row's episode at this physics step
            if not alive.any():
                break
        collision = ~alive
        period = self.n_sub * self.dt
        self.since_upshift_s = np.where(self.gear > gear0, 0.0, self.since_upshift_s + period)
        shifted = np.sign(self.gear - gear0).astype(np.int64)
        self.since_shift_s = np.where(shifted != 0, 0.0, self.since_shift_s + period)
        self.last_shift = np.where(shifted != 0, shifted, self.last_shift)

        if sc.mass_change_interval_s > 0 and isinstance(sc.mass_kg, tuple):  # paper section IV
            p = self.n_sub * self.dt / sc.mass_change_interval_s
            for r in range(n):
                if rngs[r].random() < p:
                    self.mass[r] = float(np.clip(self.mass[r] * rngs[r].uniform(0.9, 1.1),
                                                 *sc.mass_kg))

        z = self.gap()
        v_l = self.lead.speed(self.t)
        in_range = z <= self.z_sr
        fuel_rate = fuel_g / (n_done * self.dt)
        te_mean = te_sum / n_done
        d_te = np.where(np.isnan(self.prev_engine_torque), 0.0,
                        np.abs(te_mean - self.prev_engine_torque))
        self.prev_engine_torque = te_mean
        reward = self.reward(StepQuantities(
            z, in_range, self.v, sc.v_set_mps, fuel_rate, d_te, np.abs(self.gear - gear0),
            violations > 0, collision, self.z_sr, tm.fuel_max_g_s, tm.peak_engine_torque_nm,
            self.z0))
        grade = self.grade_at(self.x_host)
        info: dict[str, Any] = {
            "time_s": self.t.copy(), "gap": z, "v_host": self.v.copy(), "v_lead": v_l,
            "a_host": tm.acceleration(self.v, self.gear, self.mass, grade, torque_sum / n_done),
            "a_lead": self.lead.acceleration(self.t - self.dt),
            # at the gear the box will hold at this speed (it resolves at the next physics step)
            "engine_speed_rpm": tm.engine_speed(self.v, tm.resolve_gear(self.v, self.gear)[0])
            * 60.0 / (2.0 * np.pi),
            "engine_torque_nm": te_mean, "fuel_rate_g_s": fuel_rate,
            "traction_torque_nm": torque_sum / n_done, "proposed_torque_nm": proposed,
            "gear": self.gear.copy(), "gear_overridden": overridden, "shifted": self.gear != gear0,
            "in_range": in_range, "mass_kg": self.mass.copy(), "grade": grade,
            "v_set": np.full(n, sc.v_set_mps), "fuel_g": fuel_g, "distance_m": dist,
            "traction_energy_j": e_trac, "braking_energy_j": e_brake,
            "sim_steps": n_done, "violations": violations, "collision": collision,
            "min_gap_m": min_gap, "inrange_gap_sum_m": inrange_sum,
            "inrange_steps": inrange_steps, "gear_mask": self.gear_mask(),
        }
        if safety is not None and safety.steps:
            info["safety"] = safety.summary(getattr(self.torque_filter, "name", "custom"),
                                            lambda t: self.torque_map.action(t, *start))
        return reward, collision, info

    def truncated(self) -> np.ndarray:  # t sums dt steps: its error passes 1e-9 after ~2300 s
        return self.t >= self.lead.duration_s - 0.5 * self.dt


def split_env_kwargs(kwargs: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(ACCBatch keywords, scenario overrides) of an env's keyword arguments."""
    core = {k: v for k, v in kwargs.items() if k in CORE_KEYS}
    return core, {k: v for k, v in kwargs.items() if k not in CORE_KEYS}


