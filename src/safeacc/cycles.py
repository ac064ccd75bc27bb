"""Drive cycles: the lead vehicle's speed trace, loaded by name or CSV path, concatenated, noised.

Every loaded cycle is plausible (docs/physics.md): speeds in [0, SPEED_MAX_MPS], segment slopes
within +-CYCLE_ACCEL_MAX_MPS2, samples at least CYCLE_STEP_MIN_S apart, at most
CYCLE_DURATION_MAX_S long (`check_cycle`).

A cycle is a piecewise-linear speed trace v(t) through its samples; the lead's position is its
exact integral and its acceleration the slope of the current segment (what an ACC radar
estimates, and what the safety filter may use).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from safeacc.constants import (
    CYCLE_ACCEL_MAX_MPS2,
    CYCLE_DURATION_MAX_S,
    CYCLE_STEP_MIN_S,
    SPEED_MAX_MPS,
)
from safeacc.errors import CycleFormatError, UnknownNameError

SHIPPED = ("udds", "hwfet", "artemis_urban", "artemis_road", "artemis_motorway_130",
           "artemis_motorway_150")
DERIVED = ("ftp75",)
CYCLE_NAMES = SHIPPED + DERIVED


def _clip(x: np.ndarray | float, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """np.clip without its per-call overhead (4 us on scalars; this is the physics hot path)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class DriveCycle:
    """Speed samples `speed_mps` at strictly increasing `time_s` (starting at 0)."""

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    # derived in __post_init__: distance covered at each sample, slope of each segment
    _dist: np.ndarray = field(init=False, repr=False, compare=False)
    _slope: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.speed_mps, dtype=float)
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "speed_mps", v)
        # cumulative distance at each sample: exact integral of the linear segments
        dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        object.__setattr__(self, "_dist", dist)
        slope = np.diff(v) / np.diff(t) if len(t) > 1 else np.zeros(0)
        object.__setattr__(self, "_slope", np.append(slope, 0.0))

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def distance_m(self) -> float:
        return float(self._dist[-1])

    def _segment(self, t: np.ndarray) -> np.ndarray:
        # 1e-9 s of slack: a time accumulated as 10 x 0.1 s must land in the segment at 1 s
        k = np.searchsorted(self.time_s, t + 1e-9, side="right") - 1
        return _clip(k, 0, len(self.time_s) - 1)

    def speed(self, t: np.ndarray | float) -> np.ndarray:
        """Lead speed at time t (held at the ends)."""
        return np.interp(t, self.time_s, self.speed_mps)

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        """Slope of the segment that starts at or before t: constant over [t, t + dt) whenever
        dt divides the sample spacing, so a filter using it sees the exact lead motion."""
        return self._slope[self._segment(np.asarray(t, dtype=float))]

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Distance the lead has covered since time_s[0] (exact for the linear trace)."""
        t = _clip(np.asarray(t, dtype=float), self.time_s[0], self.time_s[-1])
        k = self._segment(t)
        tau = t - self.time_s[k]
        return self._dist[k] + self.speed_mps[k] * tau + 0.5 * self._slope[k] * tau**2

    def then(self, other: DriveCycle) -> DriveCycle:
        """This cycle followed by `other` (its first sample joins this one's last)."""
        t = np.concatenate([self.time_s, other.time_s[1:] - other.time_s[0] + self.time_s[-1]])
        v = np.concatenate([self.speed_mps, other.speed_mps[1:]])
        return DriveCycle(f"{self.name}+{other.name}", t, v)

    def with_noise(self, rng: np.random.Generator, std_mps: float = 0.5,
                   smoothing_s: float = 5.0) -> DriveCycle:
        """Coloured Gaussian noise on the speed (first-order low-pass of white noise, with
        the given stationary std), kept zero where the lead stands still, clipped at 0."""
        if std_mps <= 0:
            return self
        n = len(self.speed_mps)
        dt = float(np.median(np.diff(self.time_s))) if n > 1 else 1.0
        a = float(np.exp(-dt / smoothing_s)) if smoothing_s > 0 else 0.0
        white = rng.standard_normal(n) * std_mps * np.sqrt(1.0 - a * a)
        start = rng.standard_normal() * std_mps  # stationary from the first sample on
        noise, _ = lfilter([1.0], [1.0, -a], white, zi=[a * start])
        moving = self.speed_mps > 0.0
        v = np.where(moving, np.maximum(self.speed_mps + noise, 0.0), 0.0)
        return DriveCycle(f"{self.name}~noise", self.time_s, v)


def read_cycle_csv(source: str | Path, text: str | None = None, name: str | None = None
                   ) -> DriveCycle:
    """Parse `time_s,speed_mps` CSV; every problem raises CycleFormatError naming file and row."""
    label = str(source)
    if text is None:
        if Path(source).is_dir():
            raise CycleFormatError(f"{label}: is a directory, not a cycle CSV file")
        try:
            text = Path(source).read_text(encoding="utf-8-sig")  # a BOM is not the header
        except FileNotFoundError:
            raise UnknownNameError(
                f"unknown cycle '{label}': not a shipped cycle ({', '.join(CYCLE_NAMES)}) "
                "nor an existing CSV file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise CycleFormatError(f"{label}: cannot read ({exc})") from None
    text = text.removeprefix("\ufeff")
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise CycleFormatError(f"{label}: empty file (expected a header 'time_s,speed_mps')")
    header = [c.strip() for c in rows[0]]
    for col in ("time_s", "speed_mps"):
        if col not in header:
            raise CycleFormatError(f"{label}: row 1: missing column '{col}' (header: {header})")
        if header.count(col) > 1:  # which one is the cycle? not the first by silent choice
            raise CycleFormatError(f"{label}: row 1: column '{col}' appears "
                                   f"{header.count(col)} times (header: {header})")
    it, iv = header.index("time_s"), header.index("speed_mps")
    if len(rows) < 3:
        raise CycleFormatError(f"{label}: needs at least two data rows, found {len(rows) - 1}")
    t = np.empty(len(rows) - 1)
    v = np.empty(len(rows) - 1)
    for k, row in enumerate(rows[1:]):
        line = k + 2
        if len(row) <= max(it, iv):
            raise CycleFormatError(f"{label}: row {line}: expected {len(header)} columns, "
                                   f"found {len(row)}")
        for arr, idx, col in ((t, it, "time_s"), (v, iv, "speed_mps")):
            try:
                arr[k] = float(row[idx])
            except ValueError:
                raise CycleFormatError(
                    f"{label}: row {line}: {col} '{row[idx].strip()}' is not a number") from None
            if not np.isfinite(arr[k]):
                raise CycleFormatError(f"{label}: row {line}: {col} is not finite")
        if v[k] < 0:
            raise CycleFormatError(f"{label}: row {line}: negative speed {v[k]:g} m/s")
        if k > 0 and t[k] <= t[k - 1]:
            raise CycleFormatError(
                f"{label}: row {line}: time {t[k]:g} s is not after the previous {t[k - 1]:g} s")
        problem = _implausible(t, v, k)
        if problem:
            raise CycleFormatError(f"{label}: row {line}: {problem}")
    return DriveCycle(name or Path(label).stem, t - t[0], v)


def _implausible(t: np.ndarray, v: np.ndarray, k: int) -> str:
    """What is implausible about sample k given the samples before it ('' if nothing)."""
    if v[k] > SPEED_MAX_MPS:
        return f"speed {v[k]:g} m/s is above the plausible {SPEED_MAX_MPS:g} m/s"
    if k == 0:
        return ""
    step = t[k] - t[k - 1]
    if step < CYCLE_STEP_MIN_S * (1.0 - 1e-9):  # 1 ms apart in decimal text is not < 1 ms
        return (f"time {t[k]:g} s is only {step:g} s after the previous sample (at least "
                f"{CYCLE_STEP_MIN_S:g} s)")
    if t[k] - t[0] > CYCLE_DURATION_MAX_S:
        return (f"time {t[k]:g} s is more than {CYCLE_DURATION_MAX_S:g} s (the longest "
                "plausible cycle) after the first sample")
    accel = (v[k] - v[k - 1]) / step
    if abs(accel) > CYCLE_ACCEL_MAX_MPS2:
        return (f"acceleration {accel:g} m/s^2 from the previous sample is beyond the "
                f"plausible +-{CYCLE_ACCEL_MAX_MPS2:g} m/s^2")
    return ""


def check_cycle(cycle: DriveCycle) -> DriveCycle:
    """`cycle` itself if it is plausible (see the module doc), else a CycleFormatError
    naming the first implausible sample (a joined cycle can be too long, a DriveCycle built
    in code can be anything)."""
    t, v = np.asarray(cycle.time_s, dtype=float), np.asarray(cycle.speed_mps, dtype=float)
    if t.ndim != 1 or t.shape != v.shape or len(t) < 2:
        raise CycleFormatError(f"cycle {cycle.name}: needs matching 1-d time and speed arrays "
                               "with at least two samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise CycleFormatError(f"cycle {cycle.name}: times and speeds must be finite")
    if np.any(v < 0) or np.any(np.diff(t) <= 0):
        raise CycleFormatError(f"cycle {cycle.name}: speeds must be >= 0 and times increasing")
    if t[0] != 0.0:  # the env replays a cycle from t = 0 (a CSV is shifted there when read)
        raise CycleFormatError(f"cycle {cycle.name}: times must start at 0 s, got {t[0]:g} s")
    with np.errstate(over="ignore"):  # an overflowing slope is implausible anyway
        steps = np.diff(t)
        bad = np.concatenate([[v[0] > SPEED_MAX_MPS], (v[1:] > SPEED_MAX_MPS)
                              | (steps < CYCLE_STEP_MIN_S * (1.0 - 1e-9))
                              | (t[1:] - t[0] > CYCLE_DURATION_MAX_S)
                              | (np.abs(np.diff(v) / steps) > CYCLE_ACCEL_MAX_MPS2)])
    if bad.any():
        k = int(np.argmax(bad))
        raise CycleFormatError(f"cycle {cycle.name}: sample {k}: {_implausible(t, v, k)}")
    return cycle


def _is_file(spec: str) -> bool:
    """Path(spec).is_file(), False for a string too long to be a path (a long 'a+b+...')."""
    try:
        return Path(spec).is_file()
    except OSError:
        return False


def _shipped(name: str) -> DriveCycle:
    text = (resources.files("safeacc") / "data" / "cycles" / f"{name}.csv").read_text()
    return read_cycle_csv(f"{name}.csv", text=text, name=name)


def _ftp75() -> DriveCycle:
    """FTP-75 = UDDS seconds 0..1369, then UDDS seconds 1..505 again (hot start, no soak)."""
    udds = _shipped("udds")
    hot = udds.time_s <= 505
    second = DriveCycle("udds505", udds.time_s[hot], udds.speed_mps[hot])
    return DriveCycle("ftp75", *_joined(udds, second))


def _joined(a: DriveCycle, b: DriveCycle) -> tuple[np.ndarray, np.ndarray]:
    c = a.then(b)
    return c.time_s, c.speed_mps


def load_cycle(spec: str | Path | DriveCycle) -> DriveCycle:
    """A shipped name, `ftp75`, a CSV path, or several joined with '+' (`hwfet+artemis_road`)."""
    if isinstance(spec, DriveCycle):
        return check_cycle(spec)
    spec = str(spec).strip()
    if not spec:
        raise UnknownNameError("empty cycle name")
    parts = [p.strip() for p in spec.split("+")] if not _is_file(spec) else [spec]
    if not all(parts):
        raise UnknownNameError(f"cycle '{spec}': empty name around '+' (join cycles as "
                               "'a+b', each a shipped name or a CSV path)")
    cycles = []
    for part in parts:
        key = part.lower()
        if key in SHIPPED:
            cycles.append(_shipped(key))
        elif key in DERIVED:
            cycles.append(_ftp75())
        else:
            cycles.append(read_cycle_csv(part))
    out = cycles[0]
    for c in cycles[1:]:
        out = out.then(c)
    return check_cycle(out) if len(cycles) > 1 else out


class CycleBatch:
    """Several noisy copies of one cycle on a shared time grid, looked up at per-row times.

    The batch-first counterpart of `DriveCycle` that vectorised envs step in lockstep."""

    def __init__(self, cycle: DriveCycle, n: int) -> None:
        self.base = cycle
        self.time_s = cycle.time_s
        self.duration_s = cycle.duration_s
        self.speed_mps = np.tile(cycle.speed_mps, (n, 1))
        self._dist = np.tile(cycle._dist, (n, 1))
        self._slope = np.tile(cycle._slope, (n, 1))
        self._rows = np.arange(n)

    def set_row(self, row: int, cycle: DriveCycle) -> None:
        """Replace one row's trace (same time grid), e.g. by a noisy copy of the base."""
        self.speed_mps[row] = cycle.speed_mps
        self._dist[row] = cycle._dist
        self._slope[row] = cycle._slope

    def _at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = _clip(t, self.time_s[0], self.time_s[-1])
        k = _clip(np.searchsorted(self.time_s, t + 1e-9, side="right") - 1, 0,
                  len(self.time_s) - 1)
        return k, t - self.time_s[k]

    def speed(self, t: np.ndarray) -> np.ndarray:
        k, tau = self._at(t)
        r = self._rows
        # rounding at a segment that ends at 0 could give -3e-12 m/s: clamp
        return np.maximum(self.speed_mps[r, k] + self._slope[r, k] * tau, 0.0)

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        k, _ = self._at(t)
        return self._slope[self._rows, k]

    def position(self, t: np.ndarray) -> np.ndarray:
        k, tau = self._at(t)
        r = self._rows
        return self._dist[r, k] + self.speed_mps[r, k] * tau + 0.5 * self._slope[r, k] * tau**2
