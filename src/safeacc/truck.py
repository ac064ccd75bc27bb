"""Truck longitudinal model: resistance, AMT gearbox with clutch slip, diesel engine maps, brakes.

Batch-first: every method takes numpy arrays (or scalars) that broadcast against each other, so
one call serves one truck, a vectorised env or a mass sweep. The model knows nothing of RL.
Equations are SPEC section 2; `docs/physics.md` lists the choices the SPEC leaves open.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safeacc.truck_params import TRUCK_PRESETS, TruckParams, load_truck

__all__ = ["TRUCK_PRESETS", "ArrayLike", "OperatingPoint", "TruckModel", "TruckParams",
           "load_truck"]

G = 9.81  # m/s^2
RPM_TO_RAD_S = 2.0 * np.pi / 60.0

ArrayLike = np.ndarray | float | int


def _clip(x: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> np.ndarray:
    """np.clip without its per-call overhead (4 us on scalars; this is the physics hot path)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class OperatingPoint:
    """Engine-side result of a wheel-torque request for given speed and gear (all arrays)."""

    traction_torque_nm: np.ndarray  # what reaches the wheels (after limits)
    engine_speed_rad_s: np.ndarray
    engine_torque_nm: np.ndarray  # gross engine torque, including the accessories it drives
    service_brake_torque_nm: np.ndarray  # >= 0, wheel-side
    fuel_rate_g_s: np.ndarray
    clutch_slipping: np.ndarray

    @property
    def engine_speed_rpm(self) -> np.ndarray:
        return self.engine_speed_rad_s / RPM_TO_RAD_S


class TruckModel:
    """Longitudinal dynamics and powertrain of one truck type; masses and grades are per call."""

    def __init__(self, params: TruckParams | None = None) -> None:
        self.p = params if params is not None else load_truck()
        p = self.p
        self.r_w = p.wheel_radius_m
        self.ratios = p.gear_ratios * p.final_drive_ratio  # overall ratio per gear (index 0..n-1)
        self.w_idle = p.idle_speed_rpm * RPM_TO_RAD_S
        self.w_max = p.max_speed_rpm * RPM_TO_RAD_S
        # host speed below which even gear 1 would stall the engine: the clutch slips there
        self.v_slip = self.w_idle * self.r_w / self.ratios[0]
        self._aero = 0.5 * p.air_density_kg_m3 * p.frontal_area_m2 * p.drag_coefficient
        self.fuel_max_g_s = float(p.fuel_map_g_s.max())
        self.peak_engine_torque_nm = float(p.max_torque_nm.max())
        self._fm_w = p.fuel_map_rpm * RPM_TO_RAD_S
        self._fm_t = p.fuel_map_torque_nm
        self._fm = p.fuel_map_g_s
        self._tc_w = p.torque_curve_rpm * RPM_TO_RAD_S
        self._ge_w = p.gear_eff_speed_rpm * RPM_TO_RAD_S

    # ---------------------------------------------------------------- road loads and inertia
    def resistance(self, v: ArrayLike, mass: ArrayLike, grade: ArrayLike = 0.0) -> np.ndarray:
        """F_r = aero + rolling + gravity [N]; `grade` is rise over run (0.05 = 5 % uphill)."""
        theta = np.arctan(grade)
        v = np.asarray(v, dtype=float)
        mg = np.asarray(mass, dtype=float) * G
        return self._aero * v**2 + mg * self.p.rolling_resistance_coefficient * np.cos(theta) \
            + mg * np.sin(theta)

    def equivalent_mass(self, v: ArrayLike, gear: ArrayLike, mass: ArrayLike) -> np.ndarray:
        """m + I_w/r_w^2 + (i_g i_fd)^2 I_e / r_w^2; the engine's share drops out while the
        clutch slips (the engine then idles, decoupled from the wheels)."""
        coupled = np.asarray(v, dtype=float) >= self.v_slip
        engine = np.where(coupled, self.ratios[self._gi(gear)]**2 * self.p.engine_inertia_kg_m2
                          / self.r_w**2, 0.0)
        return np.asarray(mass, dtype=float) + self.p.wheel_inertia_kg_m2 / self.r_w**2 + engine

    def acceleration(self, v: ArrayLike, gear: ArrayLike, mass: ArrayLike, grade: ArrayLike,
                     traction_torque: ArrayLike) -> np.ndarray:
        """v' = (T_t - F_r r_w) / (m_eq r_w) (before the v >= 0 clamp of `step`)."""
        return (np.asarray(traction_torque, dtype=float) - self.resistance(v, mass, grade)
                * self.r_w) / (self.equivalent_mass(v, gear, mass) * self.r_w)

    # ---------------------------------------------------------------- gearbox
    def _gi(self, gear: ArrayLike) -> np.ndarray:
        """Gear number 1..n to index 0..n-1 (clipped)."""
        return _clip(np.asarray(gear, dtype=np.int64), 1, self.p.n_gears) - 1

    def clutch_slipping(self, v: ArrayLike) -> np.ndarray:
        return np.asarray(v, dtype=float) < self.v_slip

    def engine_speed(self, v: ArrayLike, gear: ArrayLike) -> np.ndarray:
        """w_e = v / r_w * i_g * i_fd [rad/s]; idle while the clutch slips."""
        v = np.asarray(v, dtype=float)
        w = v / self.r_w * self.ratios[self._gi(gear)]
        return np.where(v < self.v_slip, self.w_idle, w)

    def valid_gear_range(self, v: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest gear whose engine speed lies in [idle, max] at speed v.

        Below the slip speed only gear 1 is valid; above the top gear's max-speed limit only
        the top gear remains (the engine then over-revs with zero full-load torque)."""
        v = np.asarray(v, dtype=float)[..., None]
        w = v / self.r_w * self.ratios  # (..., n)
        n = np.arange(1, self.p.n_gears + 1)
        hi = np.where(w >= self.w_idle - 1e-9, n, 1).max(axis=-1)
        lo = np.where(w <= self.w_max + 1e-9, n, self.p.n_gears).min(axis=-1)
        return np.minimum(lo, hi), hi

    def resolve_gear(self, v: ArrayLike, requested: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Clip a requested gear to 1..n, then to the nearest valid gear at speed v.

        Returns (gear, overridden) where overridden says the valid-range clip changed it."""
        req = _clip(np.asarray(requested, dtype=np.int64), 1, self.p.n_gears)
        gear = _clip(req, *self.valid_gear_range(v))
        return gear, gear != req

    def gear_efficiency(self, w_e: ArrayLike, gear: ArrayLike) -> np.ndarray:
        """eta_g(w_e, gear) * eta_fd: linear in engine speed, clamped at the table's ends."""
        w_e, gi = np.broadcast_arrays(np.asarray(w_e, dtype=float), self._gi(gear))
        x = _clip(w_e, self._ge_w[0], self._ge_w[-1])
        k = _clip(np.searchsorted(self._ge_w, x, side="right") - 1, 0, len(self._ge_w) - 2)
        f = (x - self._ge_w[k]) / (self._ge_w[k + 1] - self._ge_w[k])
        lo, hi = self.p.gear_eff_table[k, gi], self.p.gear_eff_table[k + 1, gi]
        return (lo + f * (hi - lo)) * self.p.final_drive_efficiency

    # ---------------------------------------------------------------- engine
    def accessory_torque(self, w_e: ArrayLike) -> np.ndarray:
        """Fan + alternator + other accessories [N m] at engine speed w_e [rad/s]."""
        w = np.maximum(np.asarray(w_e, dtype=float), 1.0)
        fan = np.maximum(0.0052 * w**2 + 0.0013 * w - 0.0764, 0.0)
        return fan + 1901.0 / w + self.p.accessory_other_nm

    def full_load_torque(self, w_e: ArrayLike) -> np.ndarray:
        return np.interp(w_e, self._tc_w, self.p.max_torque_nm)

    def closed_throttle_torque(self, w_e: ArrayLike) -> np.ndarray:
        return np.interp(w_e, self._tc_w, self.p.closed_throttle_torque_nm)

    def fuel_rate(self, w_e: ArrayLike, engine_torque: ArrayLike) -> np.ndarray:
        """Bilinear lookup in the g/s map, floored at 0.

        Torque is clamped to the grid. The map stops at 1800 rpm while the engine revs to 2050:
        above the grid the last cell's slope in speed is extended (clamping would make high-rpm
        gears look cheap and mislead any fuel-optimal gear choice).

        Hand-written instead of scipy's RegularGridInterpolator: about 3x faster on the env's
        one point per physics step, on par on large batches (benchmarks/bench_env.py)."""
        w = np.maximum(np.asarray(w_e, dtype=float), self._fm_w[0])
        t = _clip(np.asarray(engine_torque, dtype=float), self._fm_t[0], self._fm_t[-1])
        i = _clip(np.searchsorted(self._fm_w, w, side="right") - 1, 0, len(self._fm_w) - 2)
        j = _clip(np.searchsorted(self._fm_t, t, side="right") - 1, 0, len(self._fm_t) - 2)
        fw = (w - self._fm_w[i]) / (self._fm_w[i + 1] - self._fm_w[i])
        ft = (t - self._fm_t[j]) / (self._fm_t[j + 1] - self._fm_t[j])
        m = self._fm
        f = (m[j, i] * (1 - fw) * (1 - ft) + m[j, i + 1] * fw * (1 - ft)
             + m[j + 1, i] * (1 - fw) * ft + m[j + 1, i + 1] * fw * ft)
        return np.maximum(f, 0.0)

    # ---------------------------------------------------------------- wheel-torque limits
    def _driveline(self, v: ArrayLike, gear: ArrayLike
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Engine speed, overall ratio, driveline efficiency, accessory torque, slipping."""
        w_e = self.engine_speed(v, gear)
        return (w_e, self.ratios[self._gi(gear)], self.gear_efficiency(w_e, gear),
                self.accessory_torque(w_e), self.clutch_slipping(v))

    def _limits(self, w_e: np.ndarray, ratio: np.ndarray, eta: np.ndarray, acc: np.ndarray,
                slipping: np.ndarray, mass: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        t_max = np.maximum(self.full_load_torque(w_e) - acc, 0.0) * ratio * eta
        engine_brake = (self.closed_throttle_torque(w_e) - acc) * ratio / eta
        engine_brake = np.where(slipping, 0.0, engine_brake)
        service = self.p.service_brake_max_decel_g * np.asarray(mass, dtype=float) * G * self.r_w
        return engine_brake - service, t_max

    def traction_limits(self, v: ArrayLike, gear: ArrayLike,
                        mass: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """[T_min, T_max] wheel torque the powertrain and brakes can deliver [N m].

        T_max: full-load engine torque less accessories, through gearbox and final drive.
        T_min: closed-throttle engine drag (plus accessories) seen through the driveline
        (losses add to braking), plus service brakes up to 0.3 m g r_w. While the clutch slips
        the engine does not brake the wheels."""
        return self._limits(*self._driveline(v, gear), mass)

    def operating_point(self, v: ArrayLike, gear: ArrayLike, mass: ArrayLike,
                        traction_torque: ArrayLike) -> OperatingPoint:
        """Engine torque, brake torque and fuel rate that realise a wheel torque request.

        The request is first clipped to [T_min, T_max]. Positive torque: the engine supplies
        T_t / (i eta) plus its accessories. Negative torque: the engine is motored down to its
        closed-throttle torque (partial motoring takes its fuel from the map; fully motored,
        the fuel is cut) and the service brakes supply the rest."""
        w_e, ratio, eta, acc, slipping = self._driveline(v, gear)
        t_min, t_max = self._limits(w_e, ratio, eta, acc, slipping, mass)
        t_t = _clip(np.asarray(traction_torque, dtype=float), t_min, t_max)
        braking_open = slipping & (t_t < 0)  # clutch open while braking below the slip speed
        flywheel = np.where(t_t >= 0, t_t / (ratio * eta), t_t * eta / ratio)
        flywheel = np.where(braking_open, 0.0, flywheel)
        t_e = _clip(flywheel + acc, self.closed_throttle_torque(w_e), self.full_load_torque(w_e))
        net = t_e - acc
        t_engine_wheel = np.where(net >= 0, net * ratio * eta, net * ratio / eta)
        t_engine_wheel = np.where(braking_open, 0.0, t_engine_wheel)
        brake = np.maximum(t_engine_wheel - t_t, 0.0)
        # fully motored (closed throttle) with the clutch closed: the injection is cut
        fuel_cut = (t_e <= self.closed_throttle_torque(w_e) + 1e-9) & ~slipping
        fuel = np.where(fuel_cut, 0.0, self.fuel_rate(w_e, t_e))
        return OperatingPoint(t_t, w_e, t_e, brake, fuel, slipping)

    # ---------------------------------------------------------------- one physics step
    def step(self, v: ArrayLike, gear: ArrayLike, mass: ArrayLike, grade: ArrayLike,
             traction_torque: ArrayLike, dt: float
             ) -> tuple[np.ndarray, np.ndarray, OperatingPoint]:
        """Semi-implicit Euler over dt: returns (v_next, distance travelled, operating point).

        The torque is clipped to the limits; speed is clamped at 0 (brakes and rolling
        resistance hold a stopped truck, they never push it backwards)."""
        op = self.operating_point(v, gear, mass, traction_torque)
        a = self.acceleration(v, gear, mass, grade, op.traction_torque_nm)
        v_next = np.maximum(np.asarray(v, dtype=float) + a * dt, 0.0)
        return v_next, v_next * dt, op

    # ---------------------------------------------------------------- units
    def mpg(self, distance_m: ArrayLike, fuel_g: ArrayLike) -> np.ndarray:
        """Miles per US gallon of diesel; NaN where no fuel was burnt."""
        p = self.p
        miles = np.asarray(distance_m, dtype=float) / p.metres_per_mile
        gallons = np.asarray(fuel_g, dtype=float) / 1000.0 / p.diesel_density_kg_per_l \
            / p.litres_per_us_gallon
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(gallons > 0, miles / np.where(gallons > 0, gallons, 1.0), np.nan)
