"""The bound's problem and result types: the grid, the sampled corridor, the optimum.

`safeacc.bound.dp` solves a `BoundProblem` on a `Grid` into a `BoundSolution`;
`safeacc.bound.run.build_problem` samples one from a reference run.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from safeacc.errors import ConfigError
from safeacc.truck import TruckModel

# sanity caps on the grid (far beyond any useful grid; larger values overflow the arithmetic)
MAX_DT_S, MAX_DV_MPS, MAX_DD_M, MAX_ACCEL_MPS2 = 60.0, 5.0, 100.0, 20.0


@dataclass(frozen=True)
class Grid:
    """Steps of the DP grid. The acceleration step is dv / dt (next speed on the grid);
    controls span [a_min, a_max] in that step, minus what no gear can realise."""

    dt_s: float = 1.0  # stage length (a multiple of the reference's agent period, 0.5 s)
    dv_mps: float = 0.1  # speed step
    dd_m: float = 0.5  # position step of d (host ahead of the reference)
    a_min_mps2: float = -3.6  # below the truck's full braking (-3.5 m/s^2 at 9 t, 25 m/s)
    a_max_mps2: float = 5.5  # above the truck's full traction (5.4 m/s^2 at 9 t from rest)

    @property
    def da_mps2(self) -> float:
        """The acceleration step dv / dt."""
        return self.dv_mps / self.dt_s

    def halved(self) -> Grid:
        """Every grid step halved (stage length, speed and position); the same control range."""
        return replace(self, dt_s=self.dt_s / 2, dv_mps=self.dv_mps / 2, dd_m=self.dd_m / 2)

    def as_dict(self) -> dict[str, float]:
        """The steps as a plain dict (the JSON's `grid`), with the acceleration step."""
        return {**asdict(self), "da_mps2": self.da_mps2}

    def validate(self, dt_sim_s: float, period_s: float) -> None:
        """Raise ConfigError for steps the recursion cannot use (one line naming the step)."""
        self.validate_steps()
        ratio = self.dt_s / period_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"grid dt_s {self.dt_s:g} s must be a multiple of the agent "
                              f"period {period_s:g} s (where the reference is sampled)")
        sub = self.dt_s / dt_sim_s
        if abs(sub - round(sub)) > 1e-9:
            raise ConfigError(f"grid dt_s {self.dt_s:g} s must be a multiple of dt_sim "
                              f"{dt_sim_s:g} s")

    def validate_steps(self) -> None:
        """The checks that need no reference: finite positive steps of sane size, and a
        control range holding at least one braking and one traction step (controls are whole
        multiples of da = dv / dt: a_max < da would leave the DP no way to speed up)."""
        for name, cap in (("dt_s", MAX_DT_S), ("dv_mps", MAX_DV_MPS), ("dd_m", MAX_DD_M)):
            x = getattr(self, name)
            if not (math.isfinite(x) and 0 < x <= cap):
                raise ConfigError(f"grid {name} must be a number in (0, {cap:g}], got {x}")
        lo, hi, da = self.a_min_mps2, self.a_max_mps2, self.da_mps2
        for name, a in (("a_min_mps2", lo), ("a_max_mps2", hi)):
            if not (math.isfinite(a) and abs(a) <= MAX_ACCEL_MPS2):
                raise ConfigError(f"grid {name} must be within +-{MAX_ACCEL_MPS2:g} m/s^2, "
                                  f"got {a}")
        if not (lo <= -da * (1 - 1e-9) and hi >= da * (1 - 1e-9)):
            raise ConfigError(f"grid needs a_min <= -da and a_max >= da (da = dv / dt = "
                              f"{da:g} m/s^2: no braking or no traction control otherwise), "
                              f"got {lo:g}, {hi:g}")


@dataclass(frozen=True)
class BoundProblem:
    """The corridor and the truck: everything the recursion needs, sampled at stage times.

    `x_ref_m`, `gap_ref_m`, `v_lead_mps` at the N + 1 stage boundaries `time_s`;
    `a_lead_mps2` the lead's acceleration over each of the N stages."""

    truck: TruckModel
    mass_kg: float
    grade: float
    v_set_mps: float
    z0_m: float
    dt_sim_s: float
    time_s: np.ndarray
    x_ref_m: np.ndarray
    gap_ref_m: np.ndarray
    v_lead_mps: np.ndarray
    a_lead_mps2: np.ndarray
    v0_mps: float = 0.0  # the host's initial speed (a speed-grid node)
    gear_every: int = 5  # sub-steps per gear decision (the env's agent period)
    v_end_min_mps: float = 0.0  # terminal speed: no slower than the reference ends
    v_ref_mps: np.ndarray | None = None  # reference speed at stage times: the speed cap is
    # max(v_set, v_ref(t)), never faster than both the set speed and the reference
    margin_z0_m: float = 1.0
    margin_ref_m: float = 0.0
    ecbf_gains: tuple[float, float] | None = (0.2, 5.0)
    penalty_g_per_m: float = 20.0

    @property
    def n_stages(self) -> int:
        """Number of stages N (stage boundaries are N + 1)."""
        return len(self.time_s) - 1

    def speed_cap(self) -> np.ndarray:
        """Largest allowed speed at each stage boundary: v_set, or the reference's speed where
        it is faster (an RL policy cruising 0.25 m/s over v_set for minutes would otherwise
        leave the bound no way to stay level with it)."""
        cap = np.full(len(self.time_s), float(self.v_set_mps))
        return cap if self.v_ref_mps is None else np.maximum(cap, self.v_ref_mps)

    def d_limits(self) -> tuple[float, np.ndarray]:
        """Corridor on d per stage boundary: margin_ref <= d <= z_ref - z0 - margin_z0."""
        return self.margin_ref_m, self.gap_ref_m - self.z0_m - self.margin_z0_m


@dataclass
class BoundSolution:
    """The optimum's trajectory at stage boundaries (N + 1) and its controls per stage (N)."""

    grid: Grid
    time_s: np.ndarray
    d_m: np.ndarray
    v_mps: np.ndarray
    x_m: np.ndarray
    gap_m: np.ndarray
    accel_mps2: np.ndarray
    gear: np.ndarray  # (N, gear periods per stage)
    fuel_g: np.ndarray
    value_g: float  # the recursion's value at the initial state (fuel + penalties)
    max_corridor_violation_m: float  # of the forward trajectory, at stage ends
    max_ecbf_violation_mps2: float
    states_x_controls: int  # (d node, speed node, control) triples evaluated
    wall_s: float

    @property
    def fuel_total_g(self) -> float:
        """The optimum's fuel over the episode [g] (the stage model's)."""
        return float(self.fuel_g.sum())

    @property
    def distance_m(self) -> float:
        """Distance the optimum drives [m]."""
        return float(self.x_m[-1] - self.x_m[0])
