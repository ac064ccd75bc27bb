"""The paper's ACC Markov decision process as a Gymnasium environment (SPEC sections 3-4).

A truck follows a lead vehicle that replays a drive cycle. Every agent step (0.5 s) the
agent proposes a wheel torque and a gear change; the physics runs in 0.1 s steps, and at each
of them an optional `torque_filter` (the ECBF safety layer) may replace the proposed torque.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safeacc.cycles import DriveCycle, load_cycle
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
    episode. `mass_change_interval_s` > 0 varies the mass within episodes (paper section IV)."""

    cycle: str
    v_set_mps: float
    mass_kg: Range = 9000.0
    initial_gap_m: Range = 1500.0
    grade: Grade = 0.0
    lead_noise_std_mps: float = 0.0
    mass_change_interval_s: float = 0.0


TRAIN_MASS = (5000.0, 10000.0)
TRAIN_GAP = (10.0, 1000.0)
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


class TruckACCEnv(gym.Env):
    """Truck ACC following a drive-cycle lead; Box(8) observation, Box(2) action.

    Action: [torque, gear change] in [-1, 1]. Torque maps piecewise-linearly onto
    [-`brake_range_nm`, `traction_range_nm`] (fixed, covering full braking and full traction of
    the heaviest truck); gear change thirds map to -1, 0, +1. Reward: equations (17)/(18), or
    with `reward="shaping"` the same plus -1 when the gap falls below z0 and -10 on collision.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "highway-train", *, cycle: str | None = None,
                 v_set_mps: float | None = None, mass_kg: Range | None = None,
                 initial_gap_m: Range | None = None, grade: Grade | None = None,
                 lead_noise_std_mps: float | None = None,
                 mass_change_interval_s: float | None = None, reward: str = "paper",
                 z0_m: float = 5.0, sensor_range_m: float = 350.0, dt_sim_s: float = 0.1,
                 agent_period_s: float = 0.5, truck: str = "clemson_amt",
                 render_mode: str | None = None) -> None:
        base = get_scenario(scenario) if isinstance(scenario, str) else scenario
        overrides = {k: v for k, v in dict(
            cycle=cycle, v_set_mps=v_set_mps, mass_kg=mass_kg, initial_gap_m=initial_gap_m,
            grade=grade, lead_noise_std_mps=lead_noise_std_mps,
            mass_change_interval_s=mass_change_interval_s).items() if v is not None}
        self.scenario = replace(base, **overrides)
        self.scenario_name = scenario if isinstance(scenario, str) else "custom"
        sc = self.scenario
        _check_range(sc.mass_kg, "mass_kg", 0.0)
        _check_range(sc.initial_gap_m, "initial_gap_m", 0.0)
        _check_range(sc.v_set_mps, "v_set_mps", 0.0)
        if reward not in ("paper", "shaping"):
            raise ConfigError(f"reward must be 'paper' or 'shaping', got '{reward}'")
        n_sub = agent_period_s / dt_sim_s
        if dt_sim_s <= 0 or abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ConfigError("agent_period_s must be a positive multiple of dt_sim_s")
        if not callable(sc.grade) and not np.isfinite(sc.grade):
            raise ConfigError(f"grade must be finite, got {sc.grade}")
        self.reward_mode = reward
        self.z0 = float(z0_m)
        self.z_sr = float(sensor_range_m)
        self.dt = float(dt_sim_s)
        self.n_sub = int(round(n_sub))
        self.render_mode = render_mode
        self.truck = TruckModel(load_truck(truck))
        self.base_cycle: DriveCycle = load_cycle(sc.cycle)
        self.cycle = self.base_cycle
        self.torque_filter: TorqueFilter | None = None  # the safety layer plugs in here

        m_hi = max(sc.mass_kg) if isinstance(sc.mass_kg, tuple) else sc.mass_kg
        m_hi = max(m_hi, self.truck.p.mass_range_kg[1])
        v = np.linspace(0.0, 50.0, 501)[:, None]
        gears = np.arange(1, self.truck.p.n_gears + 1)[None, :]
        lo, hi = self.truck.valid_gear_range(v[:, 0])
        valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
        t_min, t_max = self.truck.traction_limits(v, gears, m_hi)
        self.traction_range_nm = float(np.ceil(t_max[valid].max() / 1000.0) * 1000.0)
        self.brake_range_nm = float(np.ceil(-t_min[valid].min() / 1000.0) * 1000.0)

        self.observation_space = spaces.Box(-2.0, 2.0, shape=(len(OBS_KEYS),), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._state_ready = False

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
    def gear_change_from_action(a: float) -> int:
        """Thirds of [-1, 1] -> -1, 0, +1."""
        return -1 if a < -1.0 / 3.0 else (1 if a > 1.0 / 3.0 else 0)

    # ------------------------------------------------------------------ helpers
    def _grade_at(self, x: float) -> float:
        g = self.scenario.grade
        return float(g(x)) if callable(g) else float(g)

    def gap(self) -> float:
        return self.lead_offset + float(self.cycle.position(self.t)) - self.x_host

    def _observe(self) -> np.ndarray:
        z = self.gap()
        v_l = float(self.cycle.speed(self.t))
        in_range = z <= self.z_sr
        obs = np.array([
            self.v / V_SCALE,
            (v_l - self.v) / V_SCALE if in_range else 0.0,
            (z if in_range else self.z_sr) / self.z_sr,
            (self.gear - 5.5) / 4.5,
            (self.mass - 7500.0) / 2500.0,
            self._grade_at(self.x_host) / GRADE_SCALE,
            self.scenario.v_set_mps / V_SCALE,
            1.0 if in_range else 0.0,
        ], dtype=np.float32)
        return np.clip(obs, -2.0, 2.0)

    def decode_observation(self, obs: np.ndarray) -> dict[str, float]:
        """Physical values behind an observation (what a model-based controller reads)."""
        o = np.asarray(obs, dtype=float)
        return {"v_host": o[0] * V_SCALE, "v_rel": o[1] * V_SCALE, "gap": o[2] * self.z_sr,
                "gear": int(round(o[3] * 4.5 + 5.5)), "mass": o[4] * 2500.0 + 7500.0,
                "grade": o[5] * GRADE_SCALE, "v_set": o[6] * V_SCALE, "in_range": o[7] > 0.5}

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        sc = self.scenario
        rng = self.np_random
        self.cycle = (self.base_cycle.with_noise(rng, sc.lead_noise_std_mps)
                      if sc.lead_noise_std_mps > 0 else self.base_cycle)
        self.t = 0.0
        self.x_host = 0.0
        self.v = 0.0
        self.gear = 1
        self.mass = _draw(sc.mass_kg, rng)
        self.lead_offset = _draw(sc.initial_gap_m, rng)
        self.prev_engine_torque = None
        self._state_ready = True
        obs = self._observe()
        info = {"gap": self.gap(), "v_host": 0.0, "v_lead": float(self.cycle.speed(0.0)),
                "gear": 1, "mass_kg": self.mass, "in_range": self.gap() <= self.z_sr,
                "time_s": 0.0, "v_set": sc.v_set_mps}
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._state_ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,):
            raise ConfigError(f"action must have 2 entries (torque, gear change), got {a.shape}")
        if self.torque_filter is None and not np.all(np.isfinite(a)):
            raise ConfigError(f"action is not finite: {a.tolist()}")
        tm, sc = self.truck, self.scenario
        proposed = float(self.action_to_torque(a[0])) if np.isfinite(a[0]) else float(a[0])
        delta = self.gear_change_from_action(a[1]) if np.isfinite(a[1]) else 0
        gear0 = self.gear
        g, over = tm.resolve_gear(self.v, self.gear + delta)
        self.gear, overridden = int(g), bool(over)

        fuel_g = dist = torque_sum = te_sum = 0.0
        violations = inrange_steps = 0
        inrange_sum = 0.0
        min_gap = np.inf
        collision = False
        n_done = 0
        for _ in range(self.n_sub):
            g, over = tm.resolve_gear(self.v, self.gear)  # speed may leave the gear's range
            self.gear, overridden = int(g), overridden or bool(over)
            grade = self._grade_at(self.x_host)
            z = self.gap()
            v_l = float(self.cycle.speed(self.t))
            a_l = float(self.cycle.acceleration(self.t))
            torque = proposed
            if self.torque_filter is not None:
                state = FollowState(z, self.v, v_l, a_l, self.mass, grade, self.gear, self.dt)
                torque = float(self.torque_filter(state, proposed))
            if not np.isfinite(torque):
                raise ConfigError(f"torque filter returned a non-finite torque ({torque})")
            v_next, dx, op = tm.step(self.v, self.gear, self.mass, grade, torque, self.dt)
            self.v = float(v_next)
            self.x_host += float(dx)
            self.t += self.dt
            n_done += 1
            fuel_g += float(op.fuel_rate_g_s) * self.dt
            dist += float(dx)
            torque_sum += float(op.traction_torque_nm)
            te_sum += float(op.engine_torque_nm)
            z = self.gap()
            min_gap = min(min_gap, z)
            violations += int(z < self.z0)
            if z <= self.z_sr:
                inrange_sum += z
                inrange_steps += 1
            if z <= 0.0:
                collision = True
                break

        # mass varies within episodes in training scenarios (paper section IV)
        if sc.mass_change_interval_s > 0 and isinstance(sc.mass_kg, tuple):
            if self.np_random.random() < self.n_sub * self.dt / sc.mass_change_interval_s:
                lo, hi = sc.mass_kg
                self.mass = float(np.clip(self.mass * self.np_random.uniform(0.9, 1.1), lo, hi))

        z = self.gap()
        v_l = float(self.cycle.speed(self.t))
        in_range = z <= self.z_sr
        fuel_rate = fuel_g / (n_done * self.dt)
        te_mean = te_sum / n_done
        d_te = 0.0 if self.prev_engine_torque is None else abs(te_mean - self.prev_engine_torque)
        self.prev_engine_torque = te_mean
        reward = self._reward(z, in_range, fuel_rate, d_te, abs(self.gear - gear0),
                              violations > 0, collision)
        terminated = collision
        truncated = (not collision) and self.t >= self.cycle.duration_s - 1e-9
        w_e = float(tm.engine_speed(self.v, self.gear))
        info = {
            "time_s": self.t, "gap": z, "v_host": self.v, "v_lead": v_l,
            "a_host": float(tm.acceleration(self.v, self.gear, self.mass,
                                            self._grade_at(self.x_host), torque_sum / n_done)),
            "a_lead": float(self.cycle.acceleration(self.t - self.dt)),
            "engine_speed_rpm": w_e * 60.0 / (2.0 * np.pi), "engine_torque_nm": te_mean,
            "fuel_rate_g_s": fuel_rate, "traction_torque_nm": torque_sum / n_done,
            "proposed_torque_nm": proposed, "gear": self.gear, "gear_overridden": overridden,
            "shifted": self.gear != gear0, "in_range": in_range, "mass_kg": self.mass,
            "grade": self._grade_at(self.x_host), "v_set": sc.v_set_mps, "fuel_g": fuel_g,
            "distance_m": dist, "sim_steps": n_done, "violations": violations,
            "collision": collision, "min_gap_m": min_gap, "inrange_gap_sum_m": inrange_sum,
            "inrange_steps": inrange_steps,
        }
        if terminated or truncated:
            self._state_ready = False
        return self._observe(), reward, terminated, truncated, info

    def _reward(self, z: float, in_range: bool, fuel_rate: float, d_te: float, d_gear: int,
                violated: bool, collision: bool) -> float:
        """Equations (17) out of range and (18) in range, weights as SPEC 4 fixes them."""
        v_set = self.scenario.v_set_mps
        tm = self.truck
        r_f = 0.175 * 0.1 ** (fuel_rate / tm.fuel_max_g_s)
        r_t = 0.075 * 0.1 ** (d_te / tm.peak_engine_torque_nm)
        r_g = 0.075 * 0.1 ** float(d_gear)
        if in_range:
            over = max(self.v - v_set, 0.0)
            r = 0.325 * 0.1 ** (z / self.z_sr) + r_f + r_t + r_g + 0.35 * 0.1 ** (over / v_set)
        else:
            r = 0.675 * 0.1 ** (abs(self.v - v_set) / v_set) + r_f + r_t + r_g
        if self.reward_mode == "shaping":
            if collision:
                r += -10.0
            elif violated:
                r += -1.0
        return float(r)
