"""Re-simulating the optimum through the real env: `TruckACCEnv` at 0.1 s behind the ECBF filter.

An open-loop replay of the DP's accelerations drifts (torque is held for an agent period while
speed and resistance change, gears can move one step per agent step, the filter may clip), so
the re-simulation tracks the planned trajectory with a feedback controller:

    a_cmd = a_plan + k_v (v_plan(t) - v) + k_x (x_plan(t) - x)

where a_plan is the plan's mean acceleration over the coming agent period, and the wheel
torque is r_w (m_eq a_cmd + F_r) at the period's mid speed (the truck model's own m_eq, F_r).
The gains put both closed-loop poles at -omega (critically damped, omega = 0.5 rad/s by
default): k_x = omega^2, k_v = 2 omega. The gear moves one step per agent step towards the
plan's gear for the period (the env's action interface allows no more). Where the plan stands
still at the period's end the torque is capped at 0: the brakes hold the truck (the plan's
stage model waits at idle fuel too) instead of pushing a creeping truck. The tracker reads the
env's exact state (time, position, speed, gear): it verifies the bound, it is not an ACC.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safeacc.bound.dp import BoundSolution
from safeacc.bound.reference import env_filter
from safeacc.constants import K1, K2
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.scenarios import Scenario
from safeacc.rollout import run_episode


class TrajectoryTracker:
    """Drives `TruckACCEnv` along a `BoundSolution`'s planned position and speed."""

    def __init__(self, env: TruckACCEnv, plan: BoundSolution, omega: float = 0.5) -> None:
        """`env` is the unwrapped env (its state and truck model are read directly)."""
        self.env = env
        self.plan = plan
        self.k_x = omega * omega
        self.k_v = 2.0 * omega
        self.period = env.n_sub * env.dt
        self.n_sub = env.n_sub
        self.dt = env.dt
        self.stage = plan.grid.dt_s
        self.grade = float(env.core.grade_at(np.zeros(1))[0])  # the bound's grade is constant

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Nothing to reset: the tracker is a function of time and the env's state."""

    def planned(self, t: float) -> tuple[float, float, int, int]:
        """(x, v) of the plan at time t, its gear and its stage index (env integrator)."""
        p = self.plan
        n = len(p.accel_mps2)
        s = min(int(np.floor(t / self.stage + 1e-9)), n - 1)
        tau = t - s * self.stage
        per = p.gear.shape[1]
        k = min(int(np.floor(tau / (self.stage / per) + 1e-9)), per - 1)
        a = float(p.accel_mps2[s])
        v = float(p.v_mps[s]) + a * tau
        # semi-implicit Euler over tau / dt sub-steps: v0 tau + a tau (tau + dt) / 2
        x = float(p.x_m[s]) + float(p.v_mps[s]) * tau + a * tau * (tau + self.dt) / 2.0
        return x, v, int(p.gear[s, k]), s

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The Box(2) action that follows the plan over the coming agent period."""
        env = self.env
        tm = env.truck
        t, x, v, gear = env.t, env.x_host, env.v, env.gear
        x_p, v_p, g_p, _ = self.planned(t)
        x_e, v_e, _, _ = self.planned(min(t + self.period, float(self.plan.time_s[-1])))
        a_plan = (v_e - v_p) / self.period
        a_cmd = a_plan + self.k_v * (v_p - v) + self.k_x * (x_p - x)
        step = int(np.sign(g_p - gear))
        new_gear = int(tm.resolve_gear(v, gear + step)[0])
        v_mid = max(v + 0.5 * a_cmd * self.period, 0.0)
        torque = float(tm.r_w * (tm.equivalent_mass(v_mid, new_gear, env.mass) * a_cmd
                                 + tm.resistance(v_mid, env.mass, self.grade)))
        if v_e <= 0.0:  # the plan stands still by the period's end: brake and hold, never
            torque = min(torque, 0.0)  # push against the rolling resistance of a creeping truck
        a = env.torque_map.action(torque, v, new_gear, env.mass, self.grade)
        return np.array([float(a), float(new_gear - gear)], dtype=np.float32)


def resimulate(scenario: Scenario, plan: BoundSolution, omega: float = 0.5,
               ecbf: bool = True, ecbf_gains: tuple[float, float] = (K1, K2),
               truck: str = "clemson_amt") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run the tracker through `TruckACCEnv` of `truck` (behind the ECBF filter with
    `ecbf_gains` unless `ecbf=False`); returns the env's episode summary and trace (as
    `run_episode`)."""
    env = TruckACCEnv(scenario, filter=env_filter("ecbf" if ecbf else "none", ecbf_gains),
                      truck=truck)
    return run_episode(env, TrajectoryTracker(env, plan, omega), seed=0)
