"""The paper's ACC Markov decision process as a Gymnasium environment (SPEC sections 3-4).

A truck follows a lead vehicle that replays a drive cycle. Every agent step (0.5 s) the
agent proposes a wheel torque and a gear change; the physics runs in 0.1 s steps, and at each
of them an optional `torque_filter` (the ECBF safety layer) may replace the proposed torque.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safeacc.cycles import CycleBatch, DriveCycle, load_cycle
from safeacc.errors import ConfigError, UnknownNameError
from safeacc.truck import FollowState, TruckModel, load_truck

Range = float | tuple[float, float]
Grade = float | Callable[[float], float]
TorqueFilter = Callable[[FollowState, float], float]

# observation scales: x / scale lands roughly in [-1, 1] (SPEC 4)
V_SCALE = 30.0  # m/s
GRADE_SCALE = 0.1  # rise over run
OBS_KEYS = ("v_host", "v_rel", "gap", "gear", "mass", "grade", "v_set", "in_range")


@dataclass(frozen=True)
class Scenario:
    """A lead cycle and the episode's conditions; a tuple (lo, hi) is drawn uniformly per
    episode. `mass_change_interval_s` > 0 varies the mass within episodes (paper section IV).

    `initial_speed_mps` > 0 starts the host moving (the paper's scenarios start at standstill),
    in a gear drawn uniformly among the valid ones, at no more than the speed that would close
    the initial gap to z0 in `INITIAL_CLOSING_TIME_S` against a standing lead."""

    cycle: str
    v_set_mps: float
    mass_kg: Range = 9000.0
    initial_gap_m: Range = 1500.0
    grade: Grade = 0.0
    lead_noise_std_mps: float = 0.0
    mass_change_interval_s: float = 0.0
    initial_speed_mps: Range = 0.0


# equations (17) out of range (w_v) and (18) in range (w_z, w_os), both with w_f, w_T, w_g,
# as SPEC section 4 fixes them
PAPER_REWARD_WEIGHTS: Mapping[str, float] = MappingProxyType(
    {"w_v": 0.675, "w_f": 0.175, "w_T": 0.075, "w_g": 0.075, "w_z": 0.325, "w_os": 0.35})

# a moving start closes the gap to z0 in no less than this at its initial speed; the paper's
# ECBF gains have k2 / k1 = 25 s, so its condition then holds at the start against a standing lead
INITIAL_CLOSING_TIME_S = 25.0
TRAIN_MASS = (5000.0, 10000.0)
# up to the eval scenarios' 1500 m: with 10-1000 m a policy cruised out of range in low gears
# at 4-6 MPG (the PID: 8-10); docs/agent.md, session 4
TRAIN_GAP = (10.0, 1500.0)
SCENARIOS: dict[str, Scenario] = {
    "urban-train": Scenario("ftp75", 15.0, TRAIN_MASS, TRAIN_GAP, 0.0, 0.5, 120.0),
    "highway-train": Scenario("hwfet+artemis_motorway_130", 25.0, TRAIN_MASS, TRAIN_GAP, 0.0,
                              0.5, 120.0),
    "urban-eval": Scenario("artemis_urban", 15.0, 9000.0, 1500.0),
    "highway-eval": Scenario("artemis_road+artemis_motorway_150", 25.0, 9000.0, 1500.0),
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UnknownNameError(
            f"unknown scenario '{name}' (known: {', '.join(SCENARIOS)})") from None


def _check_range(value: Range, what: str, low: float) -> Range:
    vals = value if isinstance(value, tuple) else (value,)
    for v in vals:
        if not np.isfinite(v) or v <= low:
            raise ConfigError(f"{what} must be a finite number > {low:g}, got {v}")
    if isinstance(value, tuple) and (len(value) != 2 or value[0] > value[1]):
        raise ConfigError(f"{what} range must be (low, high) with low <= high, got {value}")
    return value


def _draw(value: Range, rng: np.random.Generator) -> float:
    if isinstance(value, tuple):
        return float(rng.uniform(value[0], value[1]))
    return float(value)


class ACCBatch:
    """n follow episodes stepped in lockstep: the one implementation of the MDP's dynamics,
    observation and reward, used by the scalar env (n = 1) and the vector env alike.

    All state lives in arrays of shape (n,); rows are reset independently."""

    # weights of equations (17)/(18); an experiment may swap in another mapping
    # (scripts/train_reward_variant.py)
    reward_weights: Mapping[str, float] = PAPER_REWARD_WEIGHTS

    def __init__(self, n: int, scenario: Scenario, *, reward: str = "paper", z0_m: float = 5.0,
                 sensor_range_m: float = 350.0, dt_sim_s: float = 0.1,
                 agent_period_s: float = 0.5, truck: str = "clemson_amt") -> None:
        sc = scenario
        _check_range(sc.mass_kg, "mass_kg", 0.0)
        _check_range(sc.initial_gap_m, "initial_gap_m", 0.0)
        _check_range(sc.v_set_mps, "v_set_mps", 0.0)
        if sc.initial_speed_mps != 0.0:  # 0 = standstill, the paper's start
            _check_range(sc.initial_speed_mps, "initial_speed_mps", -np.inf)
            if np.min(sc.initial_speed_mps) < 0.0:
                raise ConfigError(f"initial_speed_mps must be >= 0, got {sc.initial_speed_mps}")
        if reward not in ("paper", "shaping"):
            raise ConfigError(f"reward must be 'paper' or 'shaping', got '{reward}'")
        n_sub = agent_period_s / dt_sim_s
        if dt_sim_s <= 0 or abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ConfigError("agent_period_s must be a positive multiple of dt_sim_s")
        if not callable(sc.grade) and not np.isfinite(sc.grade):
            raise ConfigError(f"grade must be finite, got {sc.grade}")
        self.n = int(n)
        self.scenario = sc
        self.reward_mode = reward
        self.z0 = float(z0_m)
        self.z_sr = float(sensor_range_m)
        self.dt = float(dt_sim_s)
        self.n_sub = int(round(n_sub))
        self.truck = TruckModel(load_truck(truck))
        self.base_cycle: DriveCycle = load_cycle(sc.cycle)
        self.lead = CycleBatch(self.base_cycle, self.n)
        self.torque_filter: Callable[[FollowState, np.ndarray], np.ndarray] | None = None

        m_hi = max(sc.mass_kg) if isinstance(sc.mass_kg, tuple) else sc.mass_kg
        m_hi = max(m_hi, self.truck.p.mass_range_kg[1])
        v = np.linspace(0.0, 50.0, 501)[:, None]
        gears = np.arange(1, self.truck.p.n_gears + 1)[None, :]
        lo, hi = self.truck.valid_gear_range(v[:, 0])
        valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
        t_min, t_max = self.truck.traction_limits(v, gears, m_hi)
        self.traction_range_nm = float(np.ceil(t_max[valid].max() / 1000.0) * 1000.0)
        self.brake_range_nm = float(np.ceil(-t_min[valid].min() / 1000.0) * 1000.0)

        z = np.zeros(self.n)
        self.t, self.x_host, self.v, self.mass, self.lead_offset = (z.copy() for _ in range(5))
        self.gear = np.ones(self.n, dtype=np.int64)
        self.prev_engine_torque = np.full(self.n, np.nan)

    # ------------------------------------------------------------------ action mapping
    def action_to_torque(self, a: float | np.ndarray) -> np.ndarray:
        """Normalised torque action -> wheel torque [N m] (piecewise linear, clipped)."""
        a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
        return np.where(a >= 0, a * self.traction_range_nm, a * self.brake_range_nm)

    def torque_to_action(self, torque: float | np.ndarray) -> np.ndarray:
        """Inverse of `action_to_torque`, clipped to [-1, 1]."""
        t = np.asarray(torque, dtype=float)
        return np.clip(np.where(t >= 0, t / self.traction_range_nm, t / self.brake_range_nm),
                       -1.0, 1.0)

    @staticmethod
    def gear_change_from_action(a: float | np.ndarray) -> np.ndarray:
        """Thirds of [-1, 1] -> -1, 0, +1 (non-finite -> 0)."""
        a = np.asarray(a, dtype=float)
        return np.where(a < -1.0 / 3.0, -1, np.where(a > 1.0 / 3.0, 1, 0))

    def decode_observation(self, obs: np.ndarray) -> dict[str, Any]:
        """Physical values behind one observation (what a model-based controller reads)."""
        o = np.asarray(obs, dtype=float)
        return {"v_host": o[0] * V_SCALE, "v_rel": o[1] * V_SCALE, "gap": o[2] * self.z_sr,
                "gear": int(round(o[3] * 4.5 + 5.5)), "mass": o[4] * 2500.0 + 7500.0,
                "grade": o[5] * GRADE_SCALE, "v_set": o[6] * V_SCALE, "in_range": o[7] > 0.5}

    # ------------------------------------------------------------------ state
    def grade_at(self, x: np.ndarray) -> np.ndarray:
        g = self.scenario.grade
        if callable(g):
            return np.array([float(g(float(xi))) for xi in np.atleast_1d(x)])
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
        self.mass[row] = _draw(sc.mass_kg, rng)
        self.lead_offset[row] = _draw(sc.initial_gap_m, rng)
        self.prev_engine_torque[row] = np.nan
        if sc.initial_speed_mps != 0.0:  # drawn only then: standstill starts keep their streams
            v_lead0 = float(self.lead.speed(self.t)[row])
            v_cap = v_lead0 + max(self.gap()[row] - self.z0, 0.0) / INITIAL_CLOSING_TIME_S
            self.v[row] = min(_draw(sc.initial_speed_mps, rng), v_cap)
            lo, hi = self.truck.valid_gear_range(self.v[row : row + 1])
            self.gear[row] = int(rng.integers(lo[0], hi[0] + 1))

    def row_cycle(self, row: int) -> DriveCycle:
        """The lead trace of one row as a DriveCycle (noisy copy included)."""
        return DriveCycle(self.base_cycle.name, self.lead.time_s, self.lead.speed_mps[row])

    def observe(self) -> np.ndarray:
        z = self.gap()
        v_l = self.lead.speed(self.t)
        in_range = z <= self.z_sr
        obs = np.stack([
            self.v / V_SCALE,
            np.where(in_range, (v_l - self.v) / V_SCALE, 0.0),
            np.where(in_range, z, self.z_sr) / self.z_sr,
            (self.gear - 5.5) / 4.5,
            (self.mass - 7500.0) / 2500.0,
            self.grade_at(self.x_host) / GRADE_SCALE,
            np.full(self.n, self.scenario.v_set_mps / V_SCALE),
            in_range.astype(float),
        ], axis=-1)
        return np.clip(obs, -2.0, 2.0).astype(np.float32)

    # ------------------------------------------------------------------ one agent step
    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]
             ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every row one agent period; returns (reward, collision, info arrays).

        `actions` is (n, 2); a non-finite torque is passed to the torque filter as it is (the
        filter must make it safe), a non-finite gear change means no change."""
        tm, sc, n = self.truck, self.scenario, self.n
        a = np.asarray(actions, dtype=float).reshape(n, 2)
        finite = np.isfinite(a[:, 0])
        proposed = np.where(finite, self.action_to_torque(np.where(finite, a[:, 0], 0.0)),
                            a[:, 0])
        gear0 = self.gear.copy()
        gear, overridden = tm.resolve_gear(self.v, self.gear + self.gear_change_from_action(
            np.where(np.isfinite(a[:, 1]), a[:, 1], 0.0)))
        self.gear = gear

        fuel_g, dist, torque_sum, te_sum, e_trac, e_brake = (np.zeros(n) for _ in range(6))
        violations, inrange_steps, n_done = (np.zeros(n, dtype=np.int64) for _ in range(3))
        inrange_sum = np.zeros(n)
        min_gap = np.full(n, np.inf)
        alive = np.ones(n, dtype=bool)
        for _ in range(self.n_sub):
            gear, over = tm.resolve_gear(self.v, self.gear)  # speed may leave the gear's range
            self.gear = np.where(alive, gear, self.gear)
            overridden |= over & alive
            grade = self.grade_at(self.x_host)
            torque = proposed
            if self.torque_filter is not None:
                state = FollowState(self.gap(), self.v, self.lead.speed(self.t),
                                    self.lead.acceleration(self.t), self.mass, grade,
                                    self.gear, self.dt)
                torque = np.asarray(self.torque_filter(state, proposed), dtype=float)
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

        # mass varies within episodes in training scenarios (paper section IV)
        if sc.mass_change_interval_s > 0 and isinstance(sc.mass_kg, tuple):
            lo, hi = sc.mass_kg
            p = self.n_sub * self.dt / sc.mass_change_interval_s
            for r in range(n):
                if rngs[r].random() < p:
                    self.mass[r] = float(np.clip(self.mass[r] * rngs[r].uniform(0.9, 1.1), lo, hi))

        z = self.gap()
        v_l = self.lead.speed(self.t)
        in_range = z <= self.z_sr
        fuel_rate = fuel_g / (n_done * self.dt)
        te_mean = te_sum / n_done
        d_te = np.where(np.isnan(self.prev_engine_torque), 0.0,
                        np.abs(te_mean - self.prev_engine_torque))
        self.prev_engine_torque = te_mean
        reward = self.reward(z, in_range, fuel_rate, d_te, np.abs(self.gear - gear0),
                             violations > 0, collision)
        grade = self.grade_at(self.x_host)
        info = {
            "time_s": self.t.copy(), "gap": z, "v_host": self.v.copy(), "v_lead": v_l,
            "a_host": tm.acceleration(self.v, self.gear, self.mass, grade, torque_sum / n_done),
            "a_lead": self.lead.acceleration(self.t - self.dt),
            "engine_speed_rpm": tm.engine_speed(self.v, self.gear) * 60.0 / (2.0 * np.pi),
            "engine_torque_nm": te_mean, "fuel_rate_g_s": fuel_rate,
            "traction_torque_nm": torque_sum / n_done, "proposed_torque_nm": proposed,
            "gear": self.gear.copy(), "gear_overridden": overridden, "shifted": self.gear != gear0,
            "in_range": in_range, "mass_kg": self.mass.copy(), "grade": grade,
            "v_set": np.full(n, sc.v_set_mps), "fuel_g": fuel_g, "distance_m": dist,
            "traction_energy_j": e_trac, "braking_energy_j": e_brake,
            "sim_steps": n_done, "violations": violations, "collision": collision,
            "min_gap_m": min_gap, "inrange_gap_sum_m": inrange_sum,
            "inrange_steps": inrange_steps,
        }
        return reward, collision, info

    def truncated(self) -> np.ndarray:
        return self.t >= self.lead.duration_s - 1e-9

    def reward(self, z: np.ndarray, in_range: np.ndarray, fuel_rate: np.ndarray,
               d_te: np.ndarray, d_gear: np.ndarray, violated: np.ndarray,
               collision: np.ndarray) -> np.ndarray:
        """Equations (17) out of range and (18) in range, weights as SPEC 4 fixes them."""
        v_set = self.scenario.v_set_mps
        tm, w = self.truck, self.reward_weights
        common = (w["w_f"] * 0.1 ** (fuel_rate / tm.fuel_max_g_s)
                  + w["w_T"] * 0.1 ** (d_te / tm.peak_engine_torque_nm)
                  + w["w_g"] * 0.1 ** d_gear.astype(float))
        over = np.maximum(self.v - v_set, 0.0)
        r_in = w["w_z"] * 0.1 ** (z / self.z_sr) + w["w_os"] * 0.1 ** (over / v_set)
        r_out = w["w_v"] * 0.1 ** (np.abs(self.v - v_set) / v_set)
        r = common + np.where(in_range, r_in, r_out)
        if self.reward_mode == "shaping":
            r = r + np.where(collision, -10.0, np.where(violated, -1.0, 0.0))
        return r


def _scenario_from(scenario: str | Scenario, overrides: dict[str, Any]) -> tuple[Scenario, str]:
    base = get_scenario(scenario) if isinstance(scenario, str) else scenario
    kept = {k: v for k, v in overrides.items() if v is not None}
    return replace(base, **kept), (scenario if isinstance(scenario, str) else "custom")


def _row_property(name: str, kind: type = float) -> property:
    """A scalar attribute of the env that reads and writes row 0 of its core's state."""

    def get(self: TruckACCEnv) -> Any:
        return kind(getattr(self.core, name)[0])

    def put(self: TruckACCEnv, value: Any) -> None:
        getattr(self.core, name)[0] = value

    return property(get, put)


class TruckACCEnv(gym.Env):
    """Truck ACC following a drive-cycle lead; Box(8) observation, Box(2) action.

    Action: [torque, gear change] in [-1, 1]. Torque maps piecewise-linearly onto
    [-`brake_range_nm`, `traction_range_nm`] (fixed, covering full braking and full traction of
    the heaviest truck); gear change thirds map to -1, 0, +1. Reward: equations (17)/(18), or
    with `reward="shaping"` the same plus -1 when the gap falls below z0 and -10 on collision.
    Set `torque_filter` to a callable (FollowState, proposed torque) -> torque to act at every
    physics step (here with float fields; `TruckACCVecEnv` passes arrays).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "highway-train", *, cycle: str | None = None,
                 v_set_mps: float | None = None, mass_kg: Range | None = None,
                 initial_gap_m: Range | None = None, grade: Grade | None = None,
                 lead_noise_std_mps: float | None = None,
                 mass_change_interval_s: float | None = None,
                 initial_speed_mps: Range | None = None, reward: str = "paper",
                 z0_m: float = 5.0, sensor_range_m: float = 350.0, dt_sim_s: float = 0.1,
                 agent_period_s: float = 0.5, truck: str = "clemson_amt",
                 render_mode: str | None = None) -> None:
        sc, self.scenario_name = _scenario_from(scenario, dict(
            cycle=cycle, v_set_mps=v_set_mps, mass_kg=mass_kg, initial_gap_m=initial_gap_m,
            grade=grade, lead_noise_std_mps=lead_noise_std_mps,
            mass_change_interval_s=mass_change_interval_s, initial_speed_mps=initial_speed_mps))
        self.core = ACCBatch(1, sc, reward=reward, z0_m=z0_m, sensor_range_m=sensor_range_m,
                             dt_sim_s=dt_sim_s, agent_period_s=agent_period_s, truck=truck)
        c = self.core
        self.scenario, self.truck, self.reward_mode = sc, c.truck, reward
        self.z0, self.z_sr, self.dt, self.n_sub = c.z0, c.z_sr, c.dt, c.n_sub
        self.base_cycle = c.base_cycle
        self.cycle: DriveCycle = c.base_cycle
        self.traction_range_nm, self.brake_range_nm = c.traction_range_nm, c.brake_range_nm
        self.action_to_torque, self.torque_to_action = c.action_to_torque, c.torque_to_action
        self.torque_filter: TorqueFilter | None = None  # the safety layer plugs in here
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-2.0, 2.0, shape=(len(OBS_KEYS),), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._state_ready = False

    # scalar views of the core's single row (settable, e.g. to start a test at steady state)
    t = _row_property("t")
    x_host = _row_property("x_host")
    v = _row_property("v")
    gear = _row_property("gear", int)
    mass = _row_property("mass")
    lead_offset = _row_property("lead_offset")

    @staticmethod
    def gear_change_from_action(a: float) -> int:
        """Thirds of [-1, 1] -> -1, 0, +1."""
        return int(ACCBatch.gear_change_from_action(a))

    def gap(self) -> float:
        return float(self.core.gap()[0])

    def decode_observation(self, obs: np.ndarray) -> dict[str, float]:
        """Physical values behind an observation (what a model-based controller reads)."""
        return self.core.decode_observation(obs)

    def _scalar_filter(self, state: FollowState, proposed: np.ndarray) -> np.ndarray:
        s = FollowState(*(float(np.asarray(x).reshape(-1)[0]) for x in (
            state.gap_m, state.v_host_mps, state.v_lead_mps, state.lead_accel_mps2,
            state.mass_kg, state.grade)), gear=int(np.asarray(state.gear).reshape(-1)[0]),
            dt_s=state.dt_s)
        return np.array([float(self.torque_filter(s, float(proposed[0])))])

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.core.reset_row(0, self.np_random)
        self.cycle = self.core.row_cycle(0)
        self._state_ready = True
        z = self.gap()
        info = {"gap": z, "v_host": self.v, "v_lead": float(self.cycle.speed(0.0)),
                "gear": self.gear, "mass_kg": self.mass, "in_range": z <= self.z_sr,
                "time_s": 0.0, "v_set": self.scenario.v_set_mps}
        return self.core.observe()[0], info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._state_ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,):
            raise ConfigError(f"action must have 2 entries (torque, gear change), got {a.shape}")
        if self.torque_filter is None and not np.all(np.isfinite(a)):
            raise ConfigError(f"action is not finite: {a.tolist()}")
        self.core.torque_filter = self._scalar_filter if self.torque_filter else None
        reward, collision, arrays = self.core.step(a[None, :], [self.np_random])
        info = {k: v[0].item() for k, v in arrays.items()}
        terminated = bool(collision[0])
        truncated = (not terminated) and bool(self.core.truncated()[0])
        if terminated or truncated:
            self._state_ready = False
        return self.core.observe()[0], float(reward[0]), terminated, truncated, info
