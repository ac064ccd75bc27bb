"""`TruckACCEnv`: the paper's ACC MDP as a Gymnasium environment for one episode.

Its dynamics, observation and reward are `ACCBatch`'s (`envs.core`) with n = 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from safeacc.cycles import DriveCycle
from safeacc.envs.actions import gear_change
from safeacc.envs.core import (
    CORE_KEYS,
    ACCBatch,
    TorqueFilter,
    action_space,
)
from safeacc.envs.observation import observation_space
from safeacc.envs.scenarios import Grade, Range, Scenario, scenario_from
from safeacc.errors import ConfigError
from safeacc.safety.barriers import BarrierFilter, FollowState


def _row_property(name: str, kind: type = float) -> property:
    """A scalar attribute of the env that reads and writes row 0 of its core's state."""

    def get(self: TruckACCEnv) -> Any:
        return kind(getattr(self.core, name)[0])

    def put(self: TruckACCEnv, value: Any) -> None:
        getattr(self.core, name)[0] = value

    return property(get, put)


def _first(x: Any) -> float:
    """Row 0 of a scalar or an array, as a float."""
    return float(np.asarray(x).reshape(-1)[0])


def _scalars(info: Mapping[str, Any]) -> dict[str, Any]:
    """Row 0 of an info dict of arrays, as Python scalars (nested dicts too)."""
    return {k: _scalars(v) if isinstance(v, Mapping) else
            (v[0].item() if v.ndim == 1 else v[0].copy()) if isinstance(v, np.ndarray) else v
            for k, v in info.items()}


class TruckACCEnv(gym.Env):
    """Truck ACC following a drive-cycle lead; Box(8) observation, Box(2) action.

    Action: [torque, gear change] in [-1, 1]. The torque maps by `action_map`
    (`safeacc.envs.actions`): "truck" (default) 0 at the road load, +1 / -1 at the gear's full
    traction / full braking; "headway" the same about the PID's headway law's torque; "fixed"
    onto [-`brake_range_nm`, `traction_range_nm`]. Gear
    change thirds map to -1, 0, +1; info["gear_mask"] says which of them the gearbox would
    carry out from the state the step ends in. Reward: `reward` names a variant
    of `safeacc.envs.reward` ("paper": equations (17)/(18); "shaping": the same plus -1 when
    the gap falls below z0 and -10 on collision; "eco": fuel priced against the headway band,
    SPEC 4), `reward_weights` overrides its weights. `truck` is a preset or a JSON file.
    `filter` installs a safety filter acting at every physics step (info["safety"] reports
    it); `obs_extras` appends SPEC 4's optional observation features (`envs.observation`);
    scenario fields (cycle, v_set_mps, mass_kg, ...) override the named scenario's.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "highway-train", *, cycle: str | None = None,
                 v_set_mps: float | None = None, mass_kg: Range | None = None,
                 initial_gap_m: Range | None = None, grade: Grade | None = None,
                 lead_noise_std_mps: float | None = None,
                 mass_change_interval_s: float | None = None,
                 initial_speed_mps: Range | None = None, render_mode: str | None = None,
                 **core: Any) -> None:
        bad = sorted(set(core) - set(CORE_KEYS))
        if bad:
            raise ConfigError(f"TruckACCEnv got unknown argument(s): {', '.join(bad)}")
        if render_mode is not None:  # metadata["render_modes"] is empty: nothing to render
            raise ConfigError(f"TruckACCEnv has no render modes, got render_mode={render_mode!r} "
                              "(plot a trace instead: safeacc evaluate --plot)")
        sc, self.scenario_name = scenario_from(scenario, dict(
            cycle=cycle, v_set_mps=v_set_mps, mass_kg=mass_kg, initial_gap_m=initial_gap_m,
            grade=grade, lead_noise_std_mps=lead_noise_std_mps,
            mass_change_interval_s=mass_change_interval_s, initial_speed_mps=initial_speed_mps))
        self.core = c = ACCBatch(1, sc, **core)
        self.scenario, self.truck, self.reward = sc, c.truck, c.reward
        self.z0, self.z_sr, self.dt, self.n_sub = c.z0, c.z_sr, c.dt, c.n_sub
        self.base_cycle = c.base_cycle
        self.cycle: DriveCycle = c.base_cycle
        self.traction_range_nm, self.brake_range_nm = c.traction_range_nm, c.brake_range_nm
        self.torque_map = c.torque_map
        self._hook: TorqueFilter | None = c.torque_filter
        self.render_mode = render_mode
        self.observation_space = observation_space(c.obs_extras)
        self.action_space = action_space()
        self._state_ready = False

    # scalar views of the core's single row (settable, e.g. to start a test at steady state)
    t = _row_property("t")
    x_host = _row_property("x_host")
    v = _row_property("v")
    gear = _row_property("gear", int)
    mass = _row_property("mass")
    lead_offset = _row_property("lead_offset")

    @property
    def torque_filter(self) -> TorqueFilter | None:
        """The safety layer's hook: a BarrierFilter acts on the core's arrays; any other
        callable (FollowState of floats, proposed float) -> float acts on this one row."""
        return self._hook

    @torque_filter.setter
    def torque_filter(self, hook: TorqueFilter | None) -> None:
        self._hook = hook
        if hook is None or isinstance(hook, BarrierFilter):
            self.core.torque_filter = hook
            return

        def row0(state: FollowState, proposed: np.ndarray) -> np.ndarray:
            s = FollowState(_first(state.gap_m), _first(state.v_host_mps),
                            _first(state.v_lead_mps), _first(state.lead_accel_mps2),
                            _first(state.mass_kg), _first(state.grade),
                            gear=int(np.asarray(state.gear).reshape(-1)[0]), dt_s=state.dt_s)
            return np.array([float(hook(s, float(proposed[0])))])

        self.core.torque_filter = row0

    @staticmethod
    def gear_change_from_action(a: float) -> int:
        """Thirds of [-1, 1] -> -1, 0, +1."""
        return int(gear_change(a))

    def gap(self) -> float:
        return float(self.core.gap()[0])

    def action_to_torque(self, a: float) -> float:
        """Wheel torque [N m] of torque action `a` in the current state and gear."""
        return float(self.core.action_to_torque(np.asarray(a, dtype=float).reshape(1))[0])

    def torque_to_action(self, torque: float) -> float:
        """The torque action that asks for `torque` [N m] in the current state and gear."""
        return float(self.core.torque_to_action(np.asarray(torque, dtype=float).reshape(1))[0])

    def decode_observation(self, obs: np.ndarray) -> dict[str, Any]:
        """Physical values behind an observation (what a model-based controller reads)."""
        return self.core.decode_observation(obs)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if options:  # the episode's conditions are the env's keywords (mass_kg=..., ...)
            raise ConfigError(f"TruckACCEnv.reset takes no options, got {sorted(options)} "
                              "(give mass_kg, initial_gap_m, ... when making the env)")
        super().reset(seed=seed)
        self.core.reset_row(0, self.np_random)
        self.cycle = self.core.row_cycle(0)
        self._state_ready = True
        z = self.gap()
        info = {"gap": z, "v_host": self.v, "v_lead": float(self.cycle.speed(0.0)),
                "gear": self.gear, "mass_kg": self.mass, "in_range": z <= self.z_sr,
                "time_s": 0.0, "v_set": self.scenario.v_set_mps,
                "gear_mask": self.core.gear_mask()[0]}
        return self.core.observe()[0], info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._state_ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,):
            raise ConfigError(f"action must have 2 entries (torque, gear change), got {a.shape}")
        if self.core.torque_filter is None and not np.all(np.isfinite(a)):
            raise ConfigError(f"action is not finite: {a.tolist()}")
        reward, collision, arrays = self.core.step(a[None, :], [self.np_random])
        info = _scalars(arrays)
        terminated = bool(collision[0])
        truncated = (not terminated) and bool(self.core.truncated()[0])
        if terminated or truncated:
            self._state_ready = False
        return self.core.observe()[0], float(reward[0]), terminated, truncated, info
