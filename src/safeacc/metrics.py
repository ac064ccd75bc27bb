"""Episode metrics (SPEC section 8), accumulated from the env's per-step `info`."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from safeacc.truck import TruckModel


@dataclass
class EpisodeMetrics:
    """Running sums over one episode; `summary()` gives the paper's metrics and more.

    Per-physics-step quantities (violations, in-range gap) come from the sub-step counts the
    env reports in `info`, so nothing is lost to the 0.5 s agent period."""

    truck: TruckModel | None = None
    distance_m: float = 0.0
    fuel_g: float = 0.0
    sim_steps: int = 0
    agent_steps: int = 0
    violations: int = 0
    collisions: int = 0
    min_gap_m: float = float("inf")
    inrange_gap_sum_m: float = 0.0
    inrange_steps: int = 0
    shifts: int = 0
    gear_overrides: int = 0
    interventions: int = 0
    infeasible: int = 0
    speed_error_sum: float = 0.0
    out_of_range_steps: int = 0
    reward_sum: float = 0.0
    # the same split by sensor range (agent steps ending out of range vs in range), to show
    # where a controller spends its fuel and earns its reward
    out_of_range_fuel_g: float = 0.0
    out_of_range_distance_m: float = 0.0
    out_of_range_reward: float = 0.0
    # wheel work: what the powertrain put in (traction) and what engine braking and the
    # service brakes took out, so stop-and-go driving shows as energy cycled, not just fuel
    traction_energy_j: float = 0.0
    braking_energy_j: float = 0.0

    def update(self, info: dict[str, Any], reward: float = 0.0) -> None:
        self.agent_steps += 1
        self.reward_sum += float(reward)
        self.distance_m += info["distance_m"]
        self.fuel_g += info["fuel_g"]
        self.traction_energy_j += info["traction_energy_j"]
        self.braking_energy_j += info["braking_energy_j"]
        self.sim_steps += info["sim_steps"]
        self.violations += info["violations"]
        self.collisions += int(info["collision"])
        self.min_gap_m = min(self.min_gap_m, info["min_gap_m"])
        self.inrange_gap_sum_m += info["inrange_gap_sum_m"]
        self.inrange_steps += info["inrange_steps"]
        self.shifts += int(info["shifted"])
        self.gear_overrides += int(info["gear_overridden"])
        if not info["in_range"]:
            self.speed_error_sum += abs(info["v_host"] - info["v_set"])
            self.out_of_range_steps += 1
            self.out_of_range_fuel_g += info["fuel_g"]
            self.out_of_range_distance_m += info["distance_m"]
            self.out_of_range_reward += float(reward)
        safety = info.get("safety")
        if safety:
            self.interventions += int(safety.get("interventions", 0))
            self.infeasible += int(safety.get("infeasible", 0))

    def summary(self) -> dict[str, float | int]:
        truck = self.truck or TruckModel()

        def mpg_of(distance_m: float, fuel_g: float) -> float:
            return float(truck.mpg(distance_m, fuel_g)) if fuel_g > 0 else float("nan")

        def per_step(total: float, steps: int) -> float:
            return total / steps if steps else float("nan")

        mpg = mpg_of(self.distance_m, self.fuel_g)
        in_steps = self.agent_steps - self.out_of_range_steps
        return {
            "mpg": mpg,
            "mean_inrange_gap_m": (self.inrange_gap_sum_m / self.inrange_steps
                                   if self.inrange_steps else float("nan")),
            "min_gap_m": self.min_gap_m,
            "violations": self.violations,
            "collisions": self.collisions,
            "interventions": self.interventions,
            "infeasible": self.infeasible,
            "distance_m": self.distance_m,
            "fuel_kg": self.fuel_g / 1000.0,
            "traction_energy_mj": self.traction_energy_j / 1e6,
            "braking_energy_mj": self.braking_energy_j / 1e6,
            "shifts": self.shifts,
            "gear_overrides": self.gear_overrides,
            "steps": self.sim_steps,
            "agent_steps": self.agent_steps,
            "inrange_fraction": self.inrange_steps / self.sim_steps if self.sim_steps else 0.0,
            "mean_speed_error_out_of_range_mps": (self.speed_error_sum / self.out_of_range_steps
                                                  if self.out_of_range_steps else float("nan")),
            "episode_return": self.reward_sum,
            "out_of_range_agent_steps": self.out_of_range_steps,
            "mpg_out_of_range": mpg_of(self.out_of_range_distance_m, self.out_of_range_fuel_g),
            "mpg_in_range": mpg_of(self.distance_m - self.out_of_range_distance_m,
                                   self.fuel_g - self.out_of_range_fuel_g),
            "reward_per_step_out_of_range": per_step(self.out_of_range_reward,
                                                     self.out_of_range_steps),
            "reward_per_step_in_range": per_step(self.reward_sum - self.out_of_range_reward,
                                                 in_steps),
        }


# EpisodeMetrics' sums, by the info key (or function of the info) each step adds
_SUMS = {"distance_m": "distance_m", "fuel_g": "fuel_g", "traction_energy_j": "traction_energy_j",
         "braking_energy_j": "braking_energy_j", "sim_steps": "sim_steps",
         "violations": "violations", "inrange_gap_sum_m": "inrange_gap_sum_m",
         "inrange_steps": "inrange_steps"}
_COUNTS = {"collisions": "collision", "shifts": "shifted", "gear_overrides": "gear_overridden"}


class BatchMetrics:
    """EpisodeMetrics for n episodes at once (a training loop's lockstep envs): arrays of the
    same running sums, updated for the rows given, read out per row as an EpisodeMetrics."""

    def __init__(self, n: int, truck: TruckModel | None = None) -> None:
        self.n, self.truck = n, truck
        self.sums: dict[str, np.ndarray] = {}
        self.reset(np.ones(n, dtype=bool))

    def reset(self, rows: np.ndarray) -> None:
        """Start the episodes of the rows in the boolean mask `rows` afresh."""
        blank = EpisodeMetrics()
        for name in [f.name for f in fields(EpisodeMetrics) if f.name != "truck"]:
            value = getattr(blank, name)
            arr = self.sums.setdefault(name, np.zeros(self.n, dtype=type(value)))
            arr[rows] = value

    def update(self, info: dict[str, Any], reward: np.ndarray, rows: np.ndarray) -> None:
        """Add one agent step of the rows in the mask `rows` (info arrays of shape (n,))."""
        s = self.sums
        r = np.asarray(rows, dtype=bool)
        s["agent_steps"] += r
        s["reward_sum"] += np.where(r, reward, 0.0)
        for name, key in _SUMS.items():
            s[name] += np.where(r, info[key], 0)
        for name, key in _COUNTS.items():
            s[name] += r & np.asarray(info[key], dtype=bool)
        s["min_gap_m"] = np.where(r, np.minimum(s["min_gap_m"], info["min_gap_m"]),
                                  s["min_gap_m"])
        out = r & ~np.asarray(info["in_range"], dtype=bool)
        s["speed_error_sum"] += np.where(out, np.abs(info["v_host"] - info["v_set"]), 0.0)
        s["out_of_range_steps"] += out
        s["out_of_range_fuel_g"] += np.where(out, info["fuel_g"], 0.0)
        s["out_of_range_distance_m"] += np.where(out, info["distance_m"], 0.0)
        s["out_of_range_reward"] += np.where(out, reward, 0.0)
        safety = info.get("safety")
        if safety:
            s["interventions"] += np.where(r, safety["interventions"], 0)
            s["infeasible"] += np.where(r, safety["infeasible"], 0)

    def row(self, i: int) -> EpisodeMetrics:
        """Row i's sums as an EpisodeMetrics (its `summary()` gives the metrics)."""
        return EpisodeMetrics(truck=self.truck, **{k: v[i].item() for k, v in self.sums.items()})

    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self.sums.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in self.sums.items():
            v[:] = np.asarray(state[k], dtype=v.dtype)
