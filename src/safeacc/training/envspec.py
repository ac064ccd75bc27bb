"""`EnvSpec`: the envs a training run trains on, as configuration that the run records.

A spec names its scenarios (built-in or custom `Scenario` objects), the reward variant and its
weight overrides, the safety filter's settings and the truck preset. `block()` is what
config.json and every checkpoint hold (weights resolved, each scenario's parameters, the truck
preset's sha256); `EnvSpec.from_block` rebuilds the spec from it, so `--resume` trains on the
envs the run started with, and refuses when they would differ.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from safeacc.constants import AGENT_PERIOD_S, DT_SIM_S, SENSOR_RANGE_M, Z0_M
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.reward import SHAPING_PENALTY
from safeacc.envs.scenarios import Scenario, get_scenario
from safeacc.errors import ConfigError
from safeacc.truck import TRUCK_PRESETS, load_truck


def truck_keyword(name_or_path: str | Path) -> str:
    """The `truck` a run records: a preset's name, or a truck file's absolute path (so the run
    resumes and evaluates from any directory), loaded and checked first."""
    load_truck(name_or_path)  # an unknown name or a bad file: one line naming it
    key = str(name_or_path)
    return key if key in TRUCK_PRESETS else str(Path(key).resolve())


@dataclass(frozen=True)
class EnvSpec:
    """Named training scenarios and the env settings they share (see the module docstring)."""

    scenarios: Mapping[str, Scenario]
    reward: str = "paper"
    reward_weights: Mapping[str, float] = field(default_factory=dict)
    filter: Mapping[str, Any] | None = None
    truck: str = "clemson_amt"
    z0_m: float = Z0_M
    sensor_range_m: float = SENSOR_RANGE_M
    dt_sim_s: float = DT_SIM_S
    agent_period_s: float = AGENT_PERIOD_S
    gear_dwell_s: float = 0.0
    shift: str = "agent"
    action_map: str = "truck"
    obs_extras: tuple[str, ...] = ()  # SPEC 4's optional observation features

    @classmethod
    def for_run(cls, safety: str, scenarios: tuple[str, ...], reward: str | None = None,
                reward_weights: Mapping[str, float] | None = None,
                filter_settings: Mapping[str, Any] | None = None,
                gear_dwell_s: float = 0.0, shift: str = "agent",
                action_map: str = "truck", obs_extras: tuple[str, ...] = (),
                truck: str = "clemson_amt") -> EnvSpec:
        """The envs of a safety mode: "ecbf" filters with the ECBF (settings overridable);
        "reward-shaping" adds the shaping penalties to the reward and has no filter; "none"
        neither. `reward` defaults to the paper's ("shaping" for reward shaping);
        `gear_dwell_s` > 0 refuses the agent's downshifts for that long after an upshift;
        `shift="economy"` lets the gearbox choose the gear (docs/physics.md); `action_map`
        is the torque action's map (`safeacc.envs.actions`); `obs_extras` appends optional
        observation features (`safeacc.envs.observation`); `truck` is a preset name or a
        JSON file (`safeacc.truck.load_truck`)."""
        weights = dict(reward_weights or {})
        if filter_settings and safety != "ecbf":
            raise ConfigError(f"filter settings given, but safety mode '{safety}' has no filter")
        if safety == "reward-shaping":
            if reward in (None, "paper"):
                reward = "shaping"
            elif reward != "shaping":
                weights = {**SHAPING_PENALTY, **weights}
        filt = {"barrier": "ecbf", **(filter_settings or {})} if safety == "ecbf" else None
        return cls(MappingProxyType({n: get_scenario(n) for n in scenarios}), reward or "paper",
                   MappingProxyType(weights), filt, truck=truck_keyword(truck),
                   gear_dwell_s=float(gear_dwell_s),
                   shift=str(shift), action_map=str(action_map),
                   obs_extras=tuple(obs_extras))

    def env_kwargs(self) -> dict[str, Any]:
        """Keywords of TruckACCEnv / TruckACCVecEnv (besides the scenario)."""
        return {"reward": self.reward, "reward_weights": dict(self.reward_weights),
                "filter": None if self.filter is None else dict(self.filter),
                "truck": self.truck, "z0_m": self.z0_m, "sensor_range_m": self.sensor_range_m,
                "dt_sim_s": self.dt_sim_s, "agent_period_s": self.agent_period_s,
                "gear_dwell_s": self.gear_dwell_s, "shift": self.shift,
                "action_map": self.action_map, "obs_extras": self.obs_extras}

    def scenario(self, name: str) -> Scenario:
        try:
            return self.scenarios[name]
        except KeyError:
            raise ConfigError(f"scenario '{name}' is not one of this run's "
                              f"({', '.join(self.scenarios)})") from None

    def make(self, name: str, max_episode_steps: int = 0) -> Any:
        """One env of scenario `name` (a TimeLimit wrapper when max_episode_steps > 0)."""
        env: Any = TruckACCEnv(self.scenario(name), **self.env_kwargs())
        env.scenario_name = name
        if max_episode_steps:
            from gymnasium.wrappers import TimeLimit

            env = TimeLimit(env, max_episode_steps)
        return env

    def block(self) -> dict[str, Any]:
        """The record of these envs (plain values): reward with every weight, filter settings,
        truck preset and its sha256, timing, and each scenario's parameters."""
        out: dict[str, Any] = {}
        scenarios = {}
        for name in self.scenarios:
            s = TruckACCEnv(self.scenario(name), **self.env_kwargs()).core.settings()
            scenarios[name] = s.pop("scenario")
            out = s
        return {**out, "scenarios": scenarios}

    @classmethod
    def from_block(cls, block: Mapping[str, Any]) -> EnvSpec:
        """The spec a `block()` record describes (ConfigError if it is malformed)."""
        try:
            scenarios = {n: Scenario.from_dict(d) for n, d in block["scenarios"].items()}
            filt = block["filter"]
            return cls(MappingProxyType(scenarios), str(block["reward"]["name"]),
                       MappingProxyType(dict(block["reward"]["weights"])),
                       None if filt is None else dict(filt), str(block["truck"]["name"]),
                       float(block["z0_m"]), float(block["sensor_range_m"]),
                       float(block["dt_sim_s"]), float(block["agent_period_s"]),
                       float(block.get("gear_dwell_s", 0.0)), str(block.get("shift", "agent")),
                       str(block.get("action_map", "fixed")),
                       tuple(str(e) for e in block.get("obs_extras", ())))
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise ConfigError(f"unreadable env block ({type(exc).__name__}: {exc})") from None
