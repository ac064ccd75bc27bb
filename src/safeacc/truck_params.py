"""A truck preset's numbers (`TruckParams`) and their strict JSON loader (`load_truck`): the
shipped presets by name, a user's file of the same layout (docs/physics.md)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.constants import MASS_TOLERANCE
from safeacc.errors import ConfigError, UnknownNameError

# where each TruckParams field lives in the JSON
FIELDS: dict[str, tuple[str, ...]] = {
    "frontal_area_m2": ("body", "frontal_area_m2"),
    "drag_coefficient": ("body", "drag_coefficient"),
    "rolling_resistance_coefficient": ("body", "rolling_resistance_coefficient"),
    "air_density_kg_m3": ("body", "air_density_kg_m3"),
    "wheel_radius_m": ("body", "wheel_radius_m"),
    "wheel_inertia_kg_m2": ("body", "wheel_inertia_kg_m2"),
    "mass_range_kg": ("body", "mass_range_kg"),
    "gear_ratios": ("transmission", "gear_ratios"),
    "final_drive_ratio": ("transmission", "final_drive_ratio"),
    "final_drive_efficiency": ("transmission", "final_drive_efficiency"),
    "gear_eff_speed_rpm": ("transmission", "gear_efficiency", "engine_speed_rpm"),
    "gear_eff_table": ("transmission", "gear_efficiency", "efficiency_by_speed_then_gear"),
    "idle_speed_rpm": ("engine", "idle_speed_rpm"),
    "max_speed_rpm": ("engine", "max_speed_rpm"),
    "engine_inertia_kg_m2": ("engine", "inertia_kg_m2"),
    "torque_curve_rpm": ("engine", "torque_curve", "engine_speed_rpm"),
    "max_torque_nm": ("engine", "torque_curve", "max_torque_nm"),
    "closed_throttle_torque_nm": ("engine", "torque_curve", "closed_throttle_torque_nm"),
    "fuel_map_rpm": ("engine", "fuel_map", "engine_speed_rpm"),
    "fuel_map_torque_nm": ("engine", "fuel_map", "engine_torque_nm"),
    "fuel_map_g_s": ("engine", "fuel_map", "fuel_rate_g_s_by_torque_then_speed"),
    "accessory_other_nm": ("engine", "accessory_torque_nm", "other"),
    "service_brake_max_decel_g": ("brakes", "service_brake_max_deceleration_g"),
    "diesel_density_kg_per_l": ("fuel", "diesel_density_kg_per_l"),
    "litres_per_us_gallon": ("fuel", "litres_per_us_gallon"),
    "metres_per_mile": ("fuel", "metres_per_mile"),
}
ARRAYS = {"mass_range_kg", "gear_ratios", "gear_eff_speed_rpm", "gear_eff_table",
          "torque_curve_rpm", "max_torque_nm", "closed_throttle_torque_nm", "fuel_map_rpm",
          "fuel_map_torque_nm", "fuel_map_g_s"}
# text a file may carry that the model does not read
METADATA = {"name", "description", "units", "provenance", "notes"}
# keys the model reads only as the formula it implements (TruckModel.accessory_torque),
# accepted only as these texts, and one it documents as not modelled (docs/physics.md),
# accepted as any number >= 0 (None here); all optional
FIXED = {("engine", "accessory_torque_nm", "fan"): "0.0052*w**2 + 0.0013*w - 0.0764 (w in "
                                                   "rad/s, floored at 0)",
         ("engine", "accessory_torque_nm", "alternator"): "1901/w (w in rad/s)",
         ("engine", "torque_response_time_constant_s"): None}


# what a road vehicle's numbers can be, in the file's units (SI, rpm, N m, g/s): wide enough
# for a van or a heavy tractor, narrow enough that a unit slip (a radius in mm, a mass in
# tonnes, a deceleration in m/s^2, speeds in rad/s, fuel in kg/s) is refused, not driven.
# field: (low, high, unit, what is checked: "all" values or the table's "peak")
PLAUSIBLE: dict[str, tuple[float, float, str, str]] = {
    "frontal_area_m2": (1.0, 20.0, "m^2", "all"),
    "drag_coefficient": (0.1, 2.0, "", "all"),
    "rolling_resistance_coefficient": (0.0, 0.1, "", "all"),  # 0.1: loose gravel
    "air_density_kg_m3": (0.5, 1.6, "kg/m^3", "all"),  # 1.6: -40 C at sea level
    "wheel_radius_m": (0.2, 1.5, "m", "all"),
    "wheel_inertia_kg_m2": (0.0, 2000.0, "kg m^2", "all"),
    "mass_range_kg": (500.0, 250_000.0, "kg", "all"),  # a road train
    "gear_ratios": (0.3, 30.0, "", "all"),
    "final_drive_ratio": (1.0, 15.0, "", "all"),
    "final_drive_efficiency": (0.5, 1.0, "", "all"),
    "gear_eff_table": (0.5, 1.0, "", "all"),
    "idle_speed_rpm": (300.0, 1500.0, "rpm", "all"),
    "max_speed_rpm": (1000.0, 25_000.0, "rpm", "all"),  # an e-motor revs to ~20 000
    "torque_curve_rpm": (1000.0, 25_000.0, "rpm", "peak"),
    "fuel_map_rpm": (1000.0, 25_000.0, "rpm", "peak"),
    "gear_eff_speed_rpm": (1000.0, 25_000.0, "rpm", "peak"),
    "fuel_map_torque_nm": (100.0, 10_000.0, "N m", "peak"),
    "engine_inertia_kg_m2": (0.0, 50.0, "kg m^2", "all"),
    "max_torque_nm": (100.0, 10_000.0, "N m", "peak"),
    "fuel_map_g_s": (0.1, 200.0, "g/s", "peak"),
    "service_brake_max_decel_g": (0.05, 1.5, "g", "all"),
    "diesel_density_kg_per_l": (0.4, 1.1, "kg/l", "all"),  # 0.4: LPG-like fuels
    "litres_per_us_gallon": (3.0, 5.0, "l", "all"),
    "metres_per_mile": (1000.0, 2000.0, "m", "all"),
}


def _at(d: dict[str, Any], path: tuple[str, ...], label: str) -> Any:
    """d[path[0]][path[1]]...; a ConfigError naming the first missing key."""
    x: Any = d
    for depth, k in enumerate(path):
        if not isinstance(x, dict):
            raise ConfigError(f"{label}: {'.'.join(path[:depth])!r} must be a JSON object")
        if k not in x:
            raise ConfigError(f"{label}: missing key {'.'.join(path[:depth + 1])!r}")
        x = x[k]
    return x


def _check_keys(d: dict[str, Any], label: str) -> None:
    """Refuse keys the model does not read (a typo would be ignored) and an accessory formula
    other than the one TruckModel implements (it would be ignored too)."""
    known = {p[:n] for p in (*FIELDS.values(), *FIXED) for n in range(1, len(p) + 1)}

    def walk(x: dict[str, Any], prefix: tuple[str, ...]) -> None:
        for k, v in x.items():
            path = (*prefix, k)
            if not prefix and k in METADATA:
                continue
            if path not in known:
                raise ConfigError(f"{label}: unknown key {'.'.join(path)!r} (the model reads "
                                  "the keys of data/trucks/clemson_amt.json)")
            if isinstance(v, dict):
                walk(v, path)

    walk(d, ())
    for path, want in FIXED.items():
        try:
            got = _at(d, path, label)
        except ConfigError:
            continue  # optional
        key = ".".join(path)
        if want is None:
            if not _number(got, key, label) >= 0:
                raise ConfigError(f"{label}: {key} must be a number >= 0, got {_short(got)}")
        elif " ".join(str(got).split()) != want:
            raise ConfigError(f"{label}: {key} must be the model's {want!r} "
                              f"(TruckModel.accessory_torque), got {_short(got)}: put a constant "
                              "difference in engine.accessory_torque_nm.other")


def _short(x: Any) -> str:
    """repr(x), cut to a line's worth (a value may be a long list)."""
    r = repr(x)
    return r if len(r) <= 60 else r[:57] + "..."


def _number(x: Any, key: str, label: str) -> float:
    """A JSON number as a float; true/false and text are refused, not converted."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ConfigError(f"{label}: {key} must be a number, got {_short(x)}")
    try:
        return float(x)
    except OverflowError:  # an int beyond float range (not printed: it may be 400 digits)
        raise ConfigError(f"{label}: {key} is out of range") from None


def _numbers(x: Any, key: str, label: str) -> np.ndarray:
    """A (nested) JSON list of numbers as a float array; anything else named."""
    def leaves(v: Any) -> None:
        if isinstance(v, list):
            for e in v:
                leaves(e)
        else:
            _number(v, key, label)

    if not isinstance(x, list):
        raise ConfigError(f"{label}: {key} must be a list of numbers, got {_short(x)}")
    leaves(x)
    try:
        return np.asarray(x, dtype=float)
    except (ValueError, OverflowError):  # ragged rows
        raise ConfigError(f"{label}: {key} must be a rectangular table of numbers") from None


@dataclass(frozen=True)
class TruckParams:
    """Every number of one truck preset (SI; engine maps in rpm, N m, g/s as in the JSON)."""

    name: str
    frontal_area_m2: float
    drag_coefficient: float
    rolling_resistance_coefficient: float
    air_density_kg_m3: float
    wheel_radius_m: float
    wheel_inertia_kg_m2: float
    mass_range_kg: tuple[float, float]
    gear_ratios: np.ndarray
    final_drive_ratio: float
    final_drive_efficiency: float
    gear_eff_speed_rpm: np.ndarray
    gear_eff_table: np.ndarray  # (speed, gear)
    idle_speed_rpm: float
    max_speed_rpm: float
    engine_inertia_kg_m2: float
    torque_curve_rpm: np.ndarray
    max_torque_nm: np.ndarray
    closed_throttle_torque_nm: np.ndarray
    fuel_map_rpm: np.ndarray
    fuel_map_torque_nm: np.ndarray
    fuel_map_g_s: np.ndarray  # (torque, speed)
    accessory_other_nm: float
    service_brake_max_decel_g: float
    diesel_density_kg_per_l: float
    litres_per_us_gallon: float
    metres_per_mile: float
    provenance: str = ""
    sha256: str = ""  # of the preset's JSON text (recorded with a training run)
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def n_gears(self) -> int:
        return len(self.gear_ratios)

    @property
    def plausible_mass_kg(self) -> tuple[float, float]:
        """The masses this preset can mean: its mass range widened by MASS_TOLERANCE
        (`safeacc.envs.scenarios.check_mass` refuses others)."""
        lo, hi = self.mass_range_kg
        return lo * (1.0 - MASS_TOLERANCE), hi * (1.0 + MASS_TOLERANCE)

    @classmethod
    def from_dict(cls, d: dict[str, Any], name: str | None = None, sha256: str = "",
                  label: str | None = None) -> TruckParams:
        """Build from the JSON layout of `data/trucks/*.json`. A missing or unknown key, a
        value that is not a JSON number (true, "3.2") or list of them, and an accessory
        formula other than the model's each name themselves (and `label`, what was read)."""
        label = label or (
            f"truck preset {name or (d.get('name', '') if isinstance(d, dict) else '')}")
        if not isinstance(d, dict):
            raise ConfigError(f"{label}: the file must hold a JSON object")
        _check_keys(d, label)
        values: dict[str, Any] = {}
        for key, path in FIELDS.items():
            raw = _at(d, path, label)
            values[key] = (_numbers(raw, ".".join(path), label) if key in ARRAYS
                           else _number(raw, ".".join(path), label))
        lo_hi = values["mass_range_kg"]
        if lo_hi.shape != (2,):
            raise ConfigError(f"{label}: body.mass_range_kg must be [low, high]")
        values["mass_range_kg"] = (float(lo_hi[0]), float(lo_hi[1]))
        p = cls(name=name or str(d.get("name", "truck")), provenance=str(d.get("provenance", "")),
                sha256=sha256, **values)
        p._validate(label)
        return p

    def _validate(self, label: str | None = None) -> None:
        label = label or f"truck preset {self.name}"
        if np.ndim(self.gear_ratios) != 1:  # before n_gears: a number or nested lists
            raise ConfigError(f"{label}: gear_ratios must be a list of numbers")
        n = self.n_gears
        fields = [f for f in self.__dataclass_fields__ if f not in ("name", "provenance",
                                                                    "sha256", "extra")]
        bad = [f for f in fields if not np.all(np.isfinite(getattr(self, f)))]  # JSON has NaN
        bad += [f for f in ("frontal_area_m2", "drag_coefficient", "air_density_kg_m3",
                            "final_drive_ratio", "final_drive_efficiency", "gear_ratios",
                            "gear_eff_table", "service_brake_max_decel_g", "metres_per_mile",
                            "diesel_density_kg_per_l", "litres_per_us_gallon")
                if not np.all(np.asarray(getattr(self, f)) > 0)]
        bad += [f for f in ("rolling_resistance_coefficient", "wheel_inertia_kg_m2",
                            "engine_inertia_kg_m2", "accessory_other_nm") if getattr(self, f) < 0]
        bad += [f for f in ("final_drive_efficiency", "gear_eff_table")
                if np.any(np.asarray(getattr(self, f)) > 1)]
        bad += ["fuel_map_g_s"] if np.any(self.fuel_map_g_s < 0) else []
        if bad or n < 2:
            raise ConfigError(f"{label}: not finite or out of range: "
                              f"{', '.join(dict.fromkeys(bad)) or 'fewer than 2 gears'}")
        checks = [  # the interpolation tables' axes: >= 2 points, strictly increasing
            (v.ndim == 1 and len(v) >= 2 and bool(np.all(np.diff(v) > 0)),
             f"{k} must be >= 2 strictly increasing values") for k, v in (
                ("gear_efficiency.engine_speed_rpm", self.gear_eff_speed_rpm),
                ("torque_curve.engine_speed_rpm", self.torque_curve_rpm),
                ("fuel_map.engine_speed_rpm", self.fuel_map_rpm),
                ("fuel_map.engine_torque_nm", self.fuel_map_torque_nm))] + [
            (self.max_torque_nm.shape == self.closed_throttle_torque_nm.shape
             == self.torque_curve_rpm.shape,
             "torque curve must give each torque at every engine_speed_rpm"),
            (self.gear_eff_table.shape == (len(self.gear_eff_speed_rpm), n),
             "gear_efficiency table must be (speeds, gears)"),
            (self.fuel_map_g_s.shape == (len(self.fuel_map_torque_nm), len(self.fuel_map_rpm)),
             "fuel map must be (torques, speeds)"),
            (bool(np.all(np.diff(self.gear_ratios) < 0)), "gear ratios must decrease"),
            (self.wheel_radius_m > 0 and self.mass_range_kg[0] > 0, "radius and mass must be > 0"),
            (self.mass_range_kg[0] < self.mass_range_kg[1], "mass range must be (low, high)"),
            (0 < self.idle_speed_rpm < self.max_speed_rpm, "need 0 < idle speed < max speed"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"{label}: {msg}")
        self._check_plausible(label)

    def _check_plausible(self, label: str) -> None:
        """Refuse a number no road vehicle has (PLAUSIBLE): most often a unit slip, which the
        model would otherwise drive as a 498 m wheel or a 5 kg truck."""
        for f, (lo, hi, unit, what) in PLAUSIBLE.items():
            v = np.asarray(getattr(self, f), dtype=float)
            x = float(v.max()) if what == "peak" else float(
                v.flat[np.argmax(np.maximum(lo - v, v - hi).ravel())])
            if not lo <= x <= hi:
                name = ".".join(FIELDS[f])
                shown = (f" peaks at {x:g}" if what == "peak" else
                         f" = {x:g}" if v.ndim == 0 else f" holds {x:g}")
                hint = f"a unit slip? it is in {unit}" if unit else "a typo? it has no unit"
                raise ConfigError(f"{label}: {name}{shown}, outside {lo:g}..{hi:g}"
                                  f"{' ' + unit if unit else ''} for a road vehicle ({hint})")


TRUCK_PRESETS = {"clemson_amt": "clemson_amt.json"}


def load_truck(name_or_path: str | Path = "clemson_amt") -> TruckParams:
    """Load a shipped preset by name (`clemson_amt`) or a JSON file of the same layout."""
    key = str(name_or_path)
    if key in TRUCK_PRESETS:
        text = (resources.files("safeacc") / "data" / "trucks" / TRUCK_PRESETS[key]).read_text()
        return TruckParams.from_dict(json.loads(text), name=key, sha256=_sha256(text))
    path = Path(key)
    if not path.is_file():
        raise UnknownNameError(
            f"unknown truck '{key}': not a preset ({', '.join(TRUCK_PRESETS)}) nor a JSON file")
    try:
        text = path.read_text()
        data = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"truck file {path}: not valid JSON ({exc})") from None
    return TruckParams.from_dict(data, name=path.stem, sha256=_sha256(text),
                                 label=f"truck file {path}")


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()
