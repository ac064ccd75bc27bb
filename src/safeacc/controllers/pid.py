"""PID ACC baseline with fuel-optimal gear choice (SPEC section 7, paper section IV).

Out of sensor range: PI control of host speed to v_set. In range: PID on the spacing error of a
constant-time-headway policy (gap_ref = z0 + 5 m + t_h v_h) plus a relative-speed term; the lower of
the two acceleration demands wins. The demand becomes a wheel torque through the truck model,
and the gear is the valid one with the lowest fuel rate for that torque, with a shift penalty
against hunting. It reads only the observation, like an agent, and acts through the same Box(2)
action.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.actions import HEADWAY_LAW as LAW
from safeacc.envs.core import ACCBatch
from safeacc.errors import ConfigError


@dataclass(frozen=True)
class PIDGains:
    """Documented choices (docs/pid.md): t_h 3.7 s plus a 5 m margin (102.5 m at 25 m/s)
    gives the paper's ~95 m mean in-range gap on highway-eval (93 m measured). The gains
    without an integrator are the "headway" action map's law (`HEADWAY_LAW`), defined there so
    that the two stay one law."""

    kp_speed: float = LAW["kp_speed"]  # (m/s^2) per (m/s) of speed error (0.4)
    ki_speed: float = 0.02  # (m/s^2) per (m s^-1 s)
    t_headway_s: float = LAW["t_headway_s"]  # 3.7 s
    kp_gap: float = LAW["kp_gap"]  # (m/s^2) per m of spacing error (0.04)
    ki_gap: float = 0.0005  # (m/s^2) per (m s)
    kd_gap: float = LAW["kd_gap"]  # (m/s^2) per (m/s) of relative speed (0.6)
    accel_max: float = LAW["accel_max"]  # comfort limits of the demand [m/s^2] (1.0, 3.5)
    decel_max: float = LAW["decel_max"]
    integral_limit: float = 0.3  # anti-windup: |integral term| <= this [m/s^2]
    # gap integral and stopped-lead hold only this close to the reference (20 m)
    integrate_within_m: float = LAW["hold_within_m"]
    standstill_margin_m: float = LAW["margin_m"]  # extra gap beyond z0 (5 m)
    hold_decel: float = LAW["hold_decel"]  # demand that holds behind a stopped lead (0.5)
    shift_penalty: float = 0.03  # a shift must save this fraction of the fuel rate
    min_dwell_s: float = 3.0  # time before shifting back against the last shift

    def __post_init__(self) -> None:
        """A NaN, infinite or negative gain (or a non-positive comfort limit) is a ConfigError
        naming the field: the controller would otherwise drive it silently."""
        for f in fields(self):
            x = getattr(self, f.name)
            positive = f.name in ("accel_max", "decel_max")
            ok = (not isinstance(x, bool) and isinstance(x, numbers.Real)  # numpy's too
                  and math.isfinite(x) and (float(x) > 0 if positive else float(x) >= 0))
            if not ok:
                raise ConfigError(f"PID gains: {f.name} must be a finite number "
                                  f"{'> 0' if positive else '>= 0'}, got {x!r}")


class PIDController:
    """Two-mode PID ACC that drives `TruckACCEnv` through its action interface."""

    def __init__(self, env: TruckACCEnv | ACCBatch, gains: PIDGains | None = None) -> None:
        """`env` supplies the truck model, periods and observation scaling (a scalar env or
        the batched core of a vector env)."""
        self.env = env
        self.g = gains or PIDGains()
        self.truck = env.truck
        self.dt = env.n_sub * env.dt
        self.z0 = env.z0
        self.gears = np.arange(1, self.truck.p.n_gears + 1)
        # behind the economy gearbox the env picks the gear for the torque, which it reads
        # in the current gear: the PID then asks for no shift and states its torque there
        self.economy = getattr(getattr(env, "core", env), "shift", "agent") == "economy"
        self.reset(None, {})

    def reset(self, obs: np.ndarray | None, info: dict[str, Any]) -> None:
        self.i_speed = 0.0
        self.i_gap = 0.0
        self.since_shift = 0.0
        self.last_shift = 0

    def demand(self, s: dict[str, float]) -> float:
        """Desired host acceleration [m/s^2] from the decoded observation."""
        g = self.g
        e_v = s["v_set"] - s["v_host"]
        self.i_speed = float(np.clip(self.i_speed + g.ki_speed * e_v * self.dt,
                                     -g.integral_limit, g.integral_limit))
        a_cruise = g.kp_speed * e_v + self.i_speed
        if not s["in_range"]:
            self.i_gap = 0.0
            return float(np.clip(a_cruise, -g.decel_max, g.accel_max))
        e_z = s["gap"] - (self.z0 + g.standstill_margin_m + g.t_headway_s * s["v_host"])
        if abs(e_z) < g.integrate_within_m:  # integrate only near the reference: no windup
            self.i_gap = float(np.clip(self.i_gap + g.ki_gap * e_z * self.dt,
                                       -g.integral_limit, g.integral_limit))
        a_follow = g.kp_gap * e_z + g.kd_gap * s["v_rel"] + self.i_gap
        v_lead = s["v_host"] + s["v_rel"]
        if v_lead < 0.2 and e_z < g.integrate_within_m:  # lead stopped ahead: stop and hold
            a_follow = min(a_follow, -g.hold_decel)
        if a_follow < a_cruise:  # following governs: keep the speed loop from winding up
            self.i_speed = min(self.i_speed, 0.0)
        return float(np.clip(min(a_cruise, a_follow), -g.decel_max, g.accel_max))

    def choose_gear(self, v: float, gear: int, mass: float, grade: float,
                    accel: float) -> tuple[int, float]:
        """Fuel-optimal valid gear for the demanded acceleration, and the wheel torque."""
        tm = self.truck
        lo, hi = tm.valid_gear_range(v)
        cand = self.gears[(self.gears >= lo) & (self.gears <= hi)]
        torque = tm.r_w * (tm.equivalent_mass(v, cand, mass) * accel
                           + tm.resistance(v, mass, grade))
        t_min, t_max = tm.traction_limits(v, cand, mass)
        fuel = tm.operating_point(v, cand, mass, torque).fuel_rate_g_s
        feasible = (torque <= t_max) & (torque >= t_min)
        if not feasible.any():  # demand beyond every gear: take the strongest one
            k = int(np.argmax(t_max) if accel > 0 else np.argmin(t_min))
            return int(cand[k]), float(torque[k])
        cost = np.where(feasible, fuel, np.inf)
        best = int(np.argmin(cost))
        here = np.flatnonzero(cand == gear)
        if here.size and feasible[here[0]]:
            k = here[0]
            # hunting guard: no shift back against the last one until the dwell has passed
            reverse = np.sign(cand[best] - gear) == -self.last_shift
            settled = self.since_shift >= self.g.min_dwell_s or not reverse
            if (not settled or cost[best] >= cost[k] * (1.0 - self.g.shift_penalty)
                    or torque[k] < 0):
                best = k  # not worth a shift (and never shift just for braking)
        return int(cand[best]), float(torque[best])

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        s = self.env.decode_observation(obs)
        # the env reports exact mass/grade in info; the observation carries them too
        accel = self.demand(s)
        target, torque = self.choose_gear(s["v_host"], s["gear"], s["mass"], s["grade"], accel)
        step = 0 if self.economy else int(np.sign(target - s["gear"]))
        self.since_shift = 0.0 if step != 0 else self.since_shift + self.dt
        self.last_shift = step if step != 0 else self.last_shift
        gear = s["gear"] + step
        if gear != target:  # one gear per agent step: recompute torque for the gear we will be in
            tm = self.truck
            torque = float(tm.r_w * (tm.equivalent_mass(s["v_host"], gear, s["mass"]) * accel
                                     + tm.resistance(s["v_host"], s["mass"], s["grade"])))
        tmap = self.env.torque_map  # the torque in the env's action map (docs/physics.md)
        ref = tmap.reference(s["v_host"], s["v_rel"], s["gap"], s["in_range"], s["v_set"],
                             self.z0)
        a = tmap.action(torque, s["v_host"], gear, s["mass"], s["grade"], ref)
        return np.array([float(a), float(step)], dtype=np.float32)
