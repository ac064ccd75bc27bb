"""The torque action's scaling (SPEC 4): how the normalised torque a in [-1, 1] becomes a wheel
torque.

* ``"truck"`` (default): state dependent and affine on each side of the road load, so that
  a = 0 holds the speed and a = +1 / -1 are the current gear's full traction T_max / full
  braking T_min: T = T_road + a (T_max - T_road) for a >= 0, T_road + a (T_road - T_min) for
  a < 0, with T_road = r_w F_r(v, m, grade) clipped to [T_min, T_max]. A Gaussian policy then
  regulates around a cruise with a resolution that is the same in every gear and at every
  speed (with the fixed map a 9 t cruise is 0.046 and the whole usable traction of gears 8-10
  at 25 m/s lies in 0..0.14).
* ``"headway"``: as "truck", but a = 0 is the torque of the PID baseline's constant-time-
  headway law without its integrators (`headway_accel`: P on the speed error out of range, P on
  the spacing error plus D on the relative speed in range, the lower wins), T_ref = r_w (m_eq
  a_ref + F_r): a residual action, so that a policy's bias moves the cruise speed and the gap
  little and a = 0 already drives like the baseline (docs/agent.md).
* ``"fixed"``: piecewise linear onto [-brake_range, +traction_range] (full braking and full
  traction of the heaviest truck in any gear), the map of the policies shipped in 2026-12.

The state is (host speed, gear in force for the step, mass, grade) and, for "headway", the
reference acceleration `accel_ref` (`TorqueMap.reference`); a controller that reads the
observation passes what it decoded, the env passes its exact state.
"""

from __future__ import annotations

import numpy as np

from safeacc.errors import ConfigError
from safeacc.shifting import economy_shift
from safeacc.truck import ArrayLike, TruckModel

ACTION_MAPS = ("truck", "headway", "fixed")
KICKDOWN_ACTION = 0.999  # shift="economy": a torque action this high asks for full traction


def gear_change(a: float | np.ndarray) -> np.ndarray:
    """The gear action's thirds of [-1, 1] -> -1, 0, +1 (non-finite -> 0)."""
    a = np.asarray(a, dtype=float)
    return np.where(a < -1.0 / 3.0, -1, np.where(a > 1.0 / 3.0, 1, 0))


def fixed_ranges(truck: TruckModel, mass_kg: float) -> tuple[float, float]:
    """(traction_range, brake_range) [N m] of the "fixed" map: the full traction and full
    braking of a truck of `mass_kg` in any valid gear at 0..50 m/s, rounded up to kN m."""
    v = np.linspace(0.0, 50.0, 501)[:, None]
    gears = np.arange(1, truck.p.n_gears + 1)[None, :]
    lo, hi = truck.valid_gear_range(v[:, 0])
    valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
    t_min, t_max = truck.traction_limits(v, gears, mass_kg)
    return (float(np.ceil(t_max[valid].max() / 1000.0) * 1000.0),
            float(np.ceil(-t_min[valid].min() / 1000.0) * 1000.0))


# "headway"'s law: the PID baseline's gains and reference gap (docs/pid.md; `PIDGains` takes its
# defaults from here), integrators left out (the road load is known exactly, so P plus this
# feed-forward holds v_set and the reference gap without a steady error)
HEADWAY_LAW = {"kp_speed": 0.4, "t_headway_s": 3.7, "margin_m": 5.0, "kp_gap": 0.04,
               "kd_gap": 0.6, "accel_max": 1.0, "decel_max": 3.5, "hold_decel": 0.5,
               "hold_within_m": 20.0}


def headway_accel(v: ArrayLike, v_rel: ArrayLike, gap: ArrayLike, in_range: ArrayLike,
                  v_set: ArrayLike, z0: float) -> np.ndarray:
    """The acceleration [m/s^2] the "headway" map's a = 0 stands for (HEADWAY_LAW): cruise to
    v_set out of range; in range the lower of that and following at z0 + margin + t_h v, held
    at -hold_decel or below when the lead has stopped near the reference."""
    k = HEADWAY_LAW
    v, v_rel, gap = (np.asarray(x, dtype=float) for x in (v, v_rel, gap))
    a_cruise = k["kp_speed"] * (np.asarray(v_set, dtype=float) - v)
    e_z = gap - (z0 + k["margin_m"] + k["t_headway_s"] * v)
    a_follow = k["kp_gap"] * e_z + k["kd_gap"] * v_rel
    stopped = (v + v_rel < 0.2) & (e_z < k["hold_within_m"])
    a_follow = np.where(stopped, np.minimum(a_follow, -k["hold_decel"]), a_follow)
    a = np.where(np.asarray(in_range, dtype=bool), np.minimum(a_cruise, a_follow), a_cruise)
    return np.clip(a, -k["decel_max"], k["accel_max"])


class TorqueMap:
    """Normalised torque action <-> wheel torque [N m] for one truck (batch-first)."""

    def __init__(self, kind: str, truck: TruckModel, traction_range_nm: float,
                 brake_range_nm: float) -> None:
        if kind not in ACTION_MAPS:
            raise ConfigError(f"action_map must be one of {', '.join(ACTION_MAPS)}, got '{kind}'")
        self.kind, self.truck = kind, truck
        self.traction_range_nm, self.brake_range_nm = traction_range_nm, brake_range_nm

    def reference(self, v: ArrayLike, v_rel: ArrayLike, gap: ArrayLike, in_range: ArrayLike,
                  v_set: ArrayLike, z0: float) -> np.ndarray:
        """The `accel_ref` of `torque` / `action` in this state: `headway_accel` for the
        "headway" map, 0 (hold the speed) for the others."""
        if self.kind == "headway":
            return headway_accel(v, v_rel, gap, in_range, v_set, z0)
        return np.zeros(np.shape(v))

    def anchors(self, v: ArrayLike, gear: ArrayLike, mass: ArrayLike, grade: ArrayLike,
                accel_ref: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T_min, T_ref, T_max): the torques a = -1, 0, +1 stand for (T_ref the torque of
        `accel_ref`, the road load at its default 0)."""
        if self.kind == "fixed":
            shape = np.broadcast_shapes(np.shape(v), np.shape(gear), np.shape(mass))
            return (np.full(shape, -self.brake_range_nm), np.zeros(shape),
                    np.full(shape, self.traction_range_nm))
        tm = self.truck
        t_min, t_max = tm.traction_limits(v, gear, mass)
        force = tm.resistance(v, mass, grade)
        if np.any(accel_ref):
            force = force + tm.equivalent_mass(v, gear, mass) * accel_ref
        t_road = np.clip(tm.r_w * force, t_min, t_max)
        return t_min, t_road, t_max

    def torque(self, a: ArrayLike, v: ArrayLike, gear: ArrayLike, mass: ArrayLike,
               grade: ArrayLike, accel_ref: ArrayLike = 0.0) -> np.ndarray:
        """Wheel torque of action a (clipped to [-1, 1])."""
        a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
        if self.kind == "fixed":
            return np.where(a >= 0, a * self.traction_range_nm, a * self.brake_range_nm)
        t_min, t_road, t_max = self.anchors(v, gear, mass, grade, accel_ref)
        return np.where(a >= 0, t_road + a * (t_max - t_road), t_road + a * (t_road - t_min))

    def action(self, torque: ArrayLike, v: ArrayLike, gear: ArrayLike, mass: ArrayLike,
               grade: ArrayLike, accel_ref: ArrayLike = 0.0) -> np.ndarray:
        """Inverse of `torque`, clipped to [-1, 1]."""
        t = np.asarray(torque, dtype=float)
        if self.kind == "fixed":
            return np.clip(np.where(t >= 0, t / self.traction_range_nm,
                                    t / self.brake_range_nm), -1.0, 1.0)
        t_min, t_road, t_max = self.anchors(v, gear, mass, grade, accel_ref)
        up, down = t_max - t_road, t_road - t_min
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(t >= t_road, np.where(up > 0, (t - t_road) / up, 1.0),
                         np.where(down > 0, (t - t_road) / down, -1.0))
        return np.clip(a, -1.0, 1.0)


def economy_actions(tmap: TorqueMap, a: np.ndarray, v: np.ndarray, gear: np.ndarray,
                    mass: np.ndarray, grade: np.ndarray, since_shift_s: np.ndarray,
                    last_shift: np.ndarray, accel_ref: ArrayLike = 0.0) -> np.ndarray:
    """(n, 2) actions with the economy gearbox's gear change (`safeacc.shifting`) in place of
    the agent's, and the torque action re-expressed in the new gear, so that the wheel torque
    is the one the agent asked in the old (clipped to the new gear's range)."""
    finite = np.isfinite(a[:, 0])
    a0 = np.clip(np.where(finite, a[:, 0], 0.0), -1.0, 1.0)
    want = tmap.torque(a0, v, gear, mass, grade, accel_ref)
    change = economy_shift(tmap.truck, v, gear, mass, want, since_shift_s, last_shift,
                           a0 >= KICKDOWN_ACTION)
    a1 = tmap.action(want, v, gear + change, mass, grade, accel_ref)
    return np.stack([np.where(finite, a1, a[:, 0]), change.astype(float)], axis=-1)
