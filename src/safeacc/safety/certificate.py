"""What a certification (`safeacc.safety.certify`) is about and what it finds: the worst case,
the grid of initial conditions with its min h, safe and admissible masks, and the whole
certificate as JSON-able values."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypedDict

import numpy as np

from safeacc.constants import (
    CYCLE_ACCEL_MAX_MPS2,
    DT_SIM_S,
    FILTER_DT_MAX_S,
    FILTER_DT_MIN_S,
    GRADE_MAX,
    SPEED_MAX_MPS,
    Z0_M,
    Z0_MAX_M,
)
from safeacc.errors import ConfigError

H_TOL_M = 1e-9  # h >= -H_TOL_M counts as safe (floating-point noise only)
SPEED_STEP_MPS = 5.0  # the envelope's default step between the plant check's host start speeds
# below LOW_SPEED_MPS (gears 1-4, where braking is weakest) the starts are LOW_SPEED_STEP_MPS
# apart (or the step, if finer): a review found failures between 0 and 5 m/s starts
LOW_SPEED_MPS = 15.0
LOW_SPEED_STEP_MPS = 1.0

# work caps of a certification (docs/safety.md section 2): estimated before anything is
# allocated, so a fine step or a long horizon is refused at once instead of hanging or asking
# for TiB (the default envelope uses 3,792 grid points, 4.2e8 plant steps and 2.3e6 Alg. 1
# samples; the paper's point 2.1e7 plant steps)
GRID_MAX_POINTS = 20_000  # initial (gap, closing speed) points
HORIZON_MAX_S = 600.0  # plant: seconds simulated after the lead and host could have stopped
T_INF_MAX_S = 600.0  # Algorithm 1's t_inf
PLANT_STEP_BUDGET = 1e9  # trajectories x physics steps (2.4x the default envelope's, ~13 min)
# random admissible plant starts between the grid's points (a sampled check, not a proof: a
# review found a failing start between two grid points; the default costs ~15 s)
OFF_GRID_STARTS = 20_000
OFF_GRID_MAX = 1_000_000
OFF_GRID_ROUNDS = 50  # rejection rounds of the off-grid sampler ...
OFF_GRID_ROUND_MAX = 2_000_000  # ... each at most this many candidates (~100 MB)
ALG1_SAMPLE_BUDGET = 1e7  # gains x grid points x time steps Algorithm 1 keeps (~0.5 GB)


def grid_count(start: float, stop: float, step: float, what: str) -> int:
    """Number of points of np.arange(start, stop + 1e-9, step), computed without allocating
    them; a ConfigError naming `what` for non-finite or non-positive inputs."""
    if not (np.isfinite([start, stop, step]).all() and step > 0):
        raise ConfigError(f"{what}: need finite numbers and a step > 0, got {start:g}.."
                          f"{stop:g} step {step:g}")
    if stop + 1e-9 <= start:
        raise ConfigError(f"{what}: the grid's end {stop:g} must exceed its start {start:g}")
    n = math.floor((stop + 1e-9 - start) / step)
    return n + 1 if start + n * step < stop + 1e-9 else n


def check_work(count: float, budget: float, what: str, hint: str) -> None:
    """A ConfigError if an estimated amount of work exceeds its documented cap."""
    if not count <= budget:
        raise ConfigError(f"{what}: {count:.3g} exceeds the cap of {budget:.3g} ({hint})")


def check_duration(value: float, cap: float, what: str) -> float:
    """`value` if it is a finite number in (0, cap] s, else a ConfigError naming `what`."""
    if not (np.isfinite(value) and 0 < value <= cap):
        raise ConfigError(f"{what} must be a finite number of seconds in (0, {cap:g}], "
                          f"got {value}")
    return float(value)


class TraceStart(TypedDict):
    """Where a traced rollout starts."""

    gap_m: float
    closing_mps: float


class PlantTraceStart(TraceStart):
    gear_request: int
    v_host_mps: float
    mass_kg: float


def describe_start(ini: PlantTraceStart) -> str:
    """A plant start in a few words (gap, closing, host speed, mass, gear request)."""
    return (f"gap {ini['gap_m']:.4g} m, closing {ini['closing_mps']:.4g} m/s, host "
            f"{ini['v_host_mps']:.4g} m/s, {ini['mass_kg']:.0f} kg, gear request "
            f"{ini['gear_request']}")


class PlantTrace(TypedDict):
    """One plant rollout: its start and h(t) (rounded lists)."""

    initial: PlantTraceStart
    t_s: list[float]
    h_m: list[float]


class PlantWorstTrace(PlantTrace):
    v_host_mps: list[float]
    v_lead_mps: list[float]


class OffGrid(TypedDict):
    """The plant check from random starts between the grid's points (`samples` admissible
    ones of the `requested`, drawn with `seed`): how many ended unsafe, and the worst one."""

    requested: int
    samples: int
    seed: int
    unsafe: int
    min_h_m: float | None
    worst_initial: PlantTraceStart | None


class Alg1Trace(TypedDict):
    """Algorithm 1 from its worst admissible start: h(t) and the final h."""

    initial: TraceStart
    t_s: list[float]
    h_m: list[float]
    h_final_m: float


@dataclass(frozen=True)
class WorstCase:
    """The certification's worst case (SI units; grade is rise over run, < 0 downhill).

    With `speed_step_mps` None it is the paper's point (eq. 11): mass `mass_kg`, host at
    `v_max_mps`. With a speed step it is an envelope: the plant starts at the host speeds of
    `start_speeds_mps` (0 to v_max) and at masses `mass_min_kg` and `mass_kg`, and eq. (11)'s
    bounds are the worst over every speed in [0, v_max] and both masses (docs/safety.md
    section 2)."""

    mass_kg: float
    grade: float
    v_max_mps: float
    lead_decel_mps2: float
    z0_m: float = Z0_M
    dt_s: float = DT_SIM_S
    mass_min_kg: float | None = None  # None: mass_kg alone
    speed_step_mps: float | None = None  # None: the host starts at v_max alone (the paper)

    @property
    def masses_kg(self) -> tuple[float, ...]:
        """The masses the plant check starts at (the ends of the range: the per-step
        acceleration at a fixed torque is monotone in mass, so its extremes are there)."""
        lo = self.mass_min_kg
        return (self.mass_kg,) if lo is None or lo >= self.mass_kg else (lo, self.mass_kg)

    @property
    def start_speeds_mps(self) -> tuple[float, ...]:
        """Host speeds the plant check starts at: v_max alone, or 0, 1, ... 14 m/s (every
        min(1, step) below 15 m/s), then every `speed_step_mps` from 15, and v_max."""
        step = self.speed_step_mps
        if step is None:
            return (self.v_max_mps,)
        fine = min(step, LOW_SPEED_STEP_MPS)
        top = min(LOW_SPEED_MPS, self.v_max_mps)
        low = [k * fine for k in range(math.ceil(top / fine - 1e-9))]
        n_high = max(0, math.ceil((self.v_max_mps - LOW_SPEED_MPS) / step - 1e-9))
        high = [LOW_SPEED_MPS + k * step for k in range(n_high)]
        return tuple(float(v) for v in low + high) + (self.v_max_mps,)

    @property
    def envelope(self) -> bool:
        """Whether this is an envelope over host speeds (not the paper's point)."""
        return self.speed_step_mps is not None

    def describe(self) -> str:
        """The worst case in a few words: the paper's point or the envelope's ranges."""
        masses = " and ".join(f"{m:g}" for m in self.masses_kg)
        if self.speed_step_mps is None:
            return (f"mass {masses} kg, grade {self.grade:g}, host at v_max "
                    f"{self.v_max_mps:.2f} m/s (the paper's worst case)")
        return (f"masses {masses} kg, grade {self.grade:g}, host from 0 to v_max "
                f"{self.v_max_mps:.2f} m/s ({len(self.start_speeds_mps)} start speeds, every "
                f"{min(LOW_SPEED_STEP_MPS, self.speed_step_mps):g} m/s below "
                f"{LOW_SPEED_MPS:g}, {self.speed_step_mps:g} above)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able fields plus the masses and start speeds they imply."""
        return {"mass_kg": self.mass_kg, "mass_min_kg": self.mass_min_kg, "grade": self.grade,
                "v_max_mps": self.v_max_mps, "lead_decel_mps2": self.lead_decel_mps2,
                "z0_m": self.z0_m, "dt_s": self.dt_s, "speed_step_mps": self.speed_step_mps,
                "envelope": self.envelope, "masses_kg": list(self.masses_kg),
                "start_speeds_mps": [round(v, 6) for v in self.start_speeds_mps]}

    def __post_init__(self) -> None:
        checks = [(self.mass_kg > 0, "mass must be > 0"),
                  (0 < self.v_max_mps <= SPEED_MAX_MPS,
                   f"v_max must be in (0, {SPEED_MAX_MPS:g}] m/s"),
                  (0 < self.lead_decel_mps2 <= CYCLE_ACCEL_MAX_MPS2,
                   f"lead deceleration must be in (0, {CYCLE_ACCEL_MAX_MPS2:g}] m/s^2"),
                  (0 <= self.z0_m <= Z0_MAX_M, f"z0 must be in [0, {Z0_MAX_M:g}] m"),
                  (FILTER_DT_MIN_S <= self.dt_s <= FILTER_DT_MAX_S,
                   f"dt must be in [{FILTER_DT_MIN_S:g}, {FILTER_DT_MAX_S:g}] s"),
                  (abs(self.grade) <= GRADE_MAX, f"|grade| must be <= {GRADE_MAX:g}")]
        vals = [self.mass_kg, self.grade, self.v_max_mps, self.lead_decel_mps2, self.z0_m,
                self.dt_s]
        if not np.all(np.isfinite(vals)):
            raise ConfigError(f"worst case must be finite numbers, got {vals}")
        for ok, msg in checks:
            if not ok:
                raise ConfigError(msg)
        if self.mass_min_kg is not None and not (np.isfinite(self.mass_min_kg)
                                                 and 0 < self.mass_min_kg <= self.mass_kg):
            raise ConfigError(f"the lightest mass must be in (0, {self.mass_kg:g}] kg, got "
                              f"{self.mass_min_kg}")
        if self.speed_step_mps is not None and not (np.isfinite(self.speed_step_mps)
                                                    and 0.5 <= self.speed_step_mps):
            raise ConfigError(f"the start-speed step must be a finite number >= 0.5 m/s, got "
                              f"{self.speed_step_mps}")


@dataclass
class Region:
    """Grid of initial conditions: min h per point, safe and admissible masks (gap x closing)."""

    gaps_m: np.ndarray
    closing_mps: np.ndarray
    min_h_m: np.ndarray
    safe: np.ndarray
    admissible: np.ndarray

    @property
    def certified(self) -> bool:
        """Every admissible grid point stays safe, and there is one (an empty admissible set
        certifies nothing: `np.all` of nothing is True)."""
        return bool(self.admissible.any() and np.all(self.safe[self.admissible]))

    def worst(self) -> tuple[int, int]:
        """Index of the admissible point with the smallest min h."""
        mh = np.where(self.admissible, self.min_h_m, np.inf)
        i, j = np.unravel_index(int(np.argmin(mh)), mh.shape)
        return int(i), int(j)

    def min_safe_gap(self) -> np.ndarray:
        """Per closing speed, the smallest gap from which every larger grid gap is safe
        (NaN if none)."""
        out = np.full(len(self.closing_mps), np.nan)
        for j in range(len(self.closing_mps)):
            bad = np.nonzero(~self.safe[:, j])[0]
            k = 0 if len(bad) == 0 else bad[-1] + 1
            if k < len(self.gaps_m):
                out[j] = self.gaps_m[k]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able grid, masks and summary numbers."""
        adm = self.admissible
        return {
            "gaps_m": self.gaps_m.tolist(), "closing_mps": self.closing_mps.tolist(),
            "min_h_m": np.round(self.min_h_m, 4).tolist(), "safe": self.safe.tolist(),
            "admissible": adm.tolist(),
            "certified_fraction_of_admissible": (float(self.safe[adm].mean()) if adm.any()
                                                 else float("nan")),
            "min_safe_gap_m_per_closing": [None if np.isnan(x) else float(x)
                                           for x in self.min_safe_gap()],
        }


@dataclass
class Certificate:
    """Everything `safeacc certify` reports."""

    barrier: str
    params: dict[str, Any]
    worst_case: WorstCase
    mu_tmax_xrm: float
    mu_tmin_xrm: float
    plant: Region
    plant_worst_trace: PlantWorstTrace
    alg1: Region | None = None
    alg1_worst_trace: Alg1Trace | None = None
    plant_safe_trace: PlantTrace | None = None
    plant_per_start: list[dict[str, Any]] = field(default_factory=list)
    alg1_undecided: int = 0  # admissible starts safe up to t_inf but not settled there
    off_grid: OffGrid | None = None  # the plant check from random starts between grid points
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def plant_certified(self) -> bool:
        """Every admissible grid start stays safe, and every random off-grid one too."""
        return self.plant.certified and (self.off_grid is None or self.off_grid["unsafe"] == 0)

    @property
    def certified(self) -> bool:
        """Plant check and (ECBF) Algorithm 1 both certified on their admissible sets."""
        return self.plant_certified and (self.alg1 is None or self.alg1.certified)

    @property
    def grid_min_h_m(self) -> float:
        """Smallest min h of the plant check over the grid's admissible starts [m]."""
        return float(np.min(np.where(self.plant.admissible, self.plant.min_h_m, np.inf)))

    @property
    def min_h_m(self) -> float:
        """Smallest min h of the plant check over the admissible starts, the grid's and the
        off-grid ones [m]."""
        off = self.off_grid["min_h_m"] if self.off_grid is not None else None
        return self.grid_min_h_m if off is None else min(self.grid_min_h_m, off)

    def to_dict(self) -> dict[str, Any]:
        """Everything as JSON-able values (keys: certified, min_h_m, plant, algorithm1...)."""
        wc = self.worst_case
        d: dict[str, Any] = {
            "certified": self.certified,
            "min_h_m": self.min_h_m,
            "barrier": self.barrier, **self.params,
            "worst_case": {**wc.to_dict(), "mu_tmax_xrm_mps2": self.mu_tmax_xrm,
                           "mu_tmin_xrm_mps2": self.mu_tmin_xrm},
            "plant": {"certified": self.plant_certified, "grid_certified": self.plant.certified,
                      "off_grid": self.off_grid, "min_h_m": self.min_h_m,
                      "grid_min_h_m": self.grid_min_h_m,  # worst_initial, t_s, h_m: its start
                      "worst_initial": self.plant_worst_trace["initial"],
                      "t_s": self.plant_worst_trace["t_s"], "h_m": self.plant_worst_trace["h_m"],
                      "region": self.plant.to_dict(),
                      "per_start_speed_and_mass": self.plant_per_start,
                      "edge_trace": self.plant_safe_trace},
        }
        if self.alg1 is not None and self.alg1_worst_trace is not None:
            a = self.alg1
            d["algorithm1"] = {
                "certified": a.certified,
                "min_h_m": float(np.min(np.where(a.admissible, a.min_h_m, np.inf))),
                "worst_start_h_final_positive": self.alg1_worst_trace["h_final_m"] > 0,
                "undecided_at_t_inf": self.alg1_undecided,
                "worst_initial": self.alg1_worst_trace["initial"],
                "t_s": self.alg1_worst_trace["t_s"], "h_m": self.alg1_worst_trace["h_m"],
                "region": a.to_dict()}
        d.update(self.extra)
        return d
