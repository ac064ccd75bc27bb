"""One bound computation end to end: reference run, corridor, DP, re-simulation, metrics."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.bound.dp import BoundProblem, BoundSolution, Grid, Progress, solve
from safeacc.bound.model import price_trajectory
from safeacc.bound.reference import ReferenceRun, check_filter_name, run_reference
from safeacc.bound.resim import resimulate
from safeacc.constants import K1, K2
from safeacc.controllers import Controller
from safeacc.cycles import DriveCycle, load_cycle
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.scenarios import Scenario, get_scenario
from safeacc.errors import ConfigError
from safeacc.truck import TruckModel, load_truck


def check_scenario(scenario: Scenario) -> None:
    """The bound needs one deterministic episode: fixed mass, gap and initial speed, no lead
    noise, no mass changes, a constant grade."""
    sc = scenario
    bad = [(isinstance(sc.mass_kg, tuple), "a fixed mass (give --mass)"),
           (isinstance(sc.initial_gap_m, tuple), "a fixed initial gap (give --initial-gap)"),
           (sc.lead_noise_std_mps > 0, "a lead without noise"),
           (sc.mass_change_interval_s > 0, "a constant mass within the episode"),
           (callable(sc.grade), "a constant grade (a number)"),
           (isinstance(sc.initial_speed_mps, tuple), "a fixed initial speed")]
    needs = [need for is_bad, need in bad if is_bad]
    if needs:  # all at once, not one per try
        hint = (" (a training scenario draws them: use an eval scenario, or --cycle without "
                "--scenario)" if len(needs) > 1 or sc.lead_noise_std_mps > 0 else "")
        raise ConfigError(f"the bound needs {', '.join(needs)}; scenario cycle '{sc.cycle}' "
                          f"has not{hint}")


def build_problem(scenario: Scenario, ref: ReferenceRun, grid: Grid, *,
                  margin_z0_m: float = 1.0, margin_ref_m: float = 0.0,
                  ecbf: bool | None = None, z0_m: float = 5.0, dt_sim_s: float = 0.1,
                  truck: TruckModel | None = None,
                  ecbf_gains: tuple[float, float] = (K1, K2)) -> BoundProblem:
    """Sample the reference's corridor and the lead at the grid's stage times.

    `ecbf` adds the ECBF filter's condition with `ecbf_gains` (k1, k2) to the DP; None follows
    the reference's env (on when the reference ran behind the filter)."""
    if ecbf is None:
        ecbf = ref.filter == "ecbf"
    check_scenario(scenario)
    grid.validate(dt_sim_s, ref.period_s)
    check_margins(margin_z0_m, margin_ref_m)
    n = ref.duration_s / grid.dt_s
    if abs(n - round(n)) > 1e-6:
        raise ConfigError(f"grid dt_s {grid.dt_s:g} s must divide the episode's "
                          f"{ref.duration_s:g} s")
    t = np.arange(int(round(n)) + 1) * grid.dt_s
    gear_every = int(round(ref.period_s / dt_sim_s))  # one gear per agent period
    x_ref, gap_ref = ref.sample(t)
    # the corridor margin_ref <= d <= gap_ref - z0 - margin_z0 may close where the reference
    # comes near z0 (the DP then keeps as close to it as it can), but not at the start or for
    # most of the episode: that is no corridor, and its "bound" would be garbage
    empty = gap_ref - z0_m - margin_z0_m < margin_ref_m
    if empty[0] or empty.mean() > 0.5:
        raise ConfigError(
            f"the margins leave no corridor: z0 + margin_z0_m + margin_ref_m = "
            f"{z0_m + margin_z0_m + margin_ref_m:g} m exceeds the reference's gap "
            + ("at the start" if empty[0] else f"at {empty.mean():.0%} of the stages")
            + f" (its median gap {float(np.median(gap_ref)):.1f} m); give smaller margins")
    cycle = load_cycle(scenario.cycle)
    return BoundProblem(
        truck=truck or TruckModel(), mass_kg=_fixed(scenario.mass_kg), v0_mps=float(ref.v_mps[0]),
        grade=_fixed(scenario.grade), v_set_mps=float(scenario.v_set_mps), z0_m=z0_m,
        dt_sim_s=dt_sim_s, time_s=t, x_ref_m=x_ref, gap_ref_m=gap_ref,
        v_lead_mps=np.asarray(cycle.speed(t), dtype=float),
        a_lead_mps2=np.asarray(cycle.acceleration(t[:-1]), dtype=float),
        margin_z0_m=margin_z0_m, margin_ref_m=margin_ref_m, gear_every=gear_every,
        v_end_min_mps=float(ref.v_mps[-1]),
        v_ref_mps=ref.sample_speed(t),
        ecbf_gains=(float(ecbf_gains[0]), float(ecbf_gains[1])) if ecbf else None)



def check_margins(margin_z0_m: float, margin_ref_m: float) -> None:
    """Both corridor margins finite and >= 0 (ConfigError naming the one that is not)."""
    for name, m in (("margin_z0_m", margin_z0_m), ("margin_ref_m", margin_ref_m)):
        if not (math.isfinite(m) and m >= 0):
            raise ConfigError(f"{name} must be a finite number >= 0, got {m}")


def _fixed(value: Any) -> float:
    """A scenario field the bound needs as one number (a range or a callable is refused)."""
    if isinstance(value, (int, float)):
        return float(value)
    raise ConfigError(f"the bound needs fixed scenario values, got {value!r}")

@dataclass
class BoundResult:
    """Everything one `compute_bound` produced; `as_json()` gives the CLI's JSON object."""

    scenario_name: str
    scenario: Scenario
    reference: ReferenceRun
    problem: BoundProblem
    solution: BoundSolution
    model_reference: dict[str, float]
    resim_summary: dict[str, Any] | None
    resim_trace: dict[str, np.ndarray] | None
    resim_behind_ecbf: dict[str, Any] | None = None
    wall: dict[str, float] = field(default_factory=dict)
    cycle: DriveCycle | None = None  # the lead's trace (loaded once)
    ecbf_gains: tuple[float, float] = (K1, K2)  # the filter's wherever it ran

    def plan_metrics(self) -> dict[str, float]:
        """The DP's own figures: MPG, fuel, distance, gaps (at the 0.1 s physics steps)."""
        sol, p = self.solution, self.problem
        tm = p.truck
        z = _dense_gap(self, sol)
        z_sr = 350.0
        inr = z <= z_sr
        return {"mpg": float(tm.mpg(sol.distance_m, sol.fuel_total_g)),
                "fuel_kg": sol.fuel_total_g / 1000.0, "distance_m": sol.distance_m,
                "mean_inrange_gap_m": float(z[inr].mean()) if inr.any() else math.nan,
                "min_gap_m": float(z.min()), "max_speed_mps": float(sol.v_mps.max())}

    def as_json(self) -> dict[str, Any]:
        """The result as a flat JSON object (NaN becomes null)."""
        m = self.plan_metrics()
        ref = self.reference.summary
        sol = self.solution
        out: dict[str, Any] = {
            "scenario": self.scenario_name, "cycle": self.scenario.cycle,
            "truck": {"name": self.reference.truck, "sha256": self.problem.truck.p.sha256},
            "mass_kg": _fixed(self.scenario.mass_kg), "v_set_mps": self.scenario.v_set_mps,
            "initial_gap_m": _fixed(self.scenario.initial_gap_m),
            "grade": _fixed(self.scenario.grade),
            **m,
            "reference": self.reference.name, "reference_filter": self.reference.filter,
            "reference_mpg": ref["mpg"], "reference_fuel_kg": ref["fuel_kg"],
            "reference_distance_m": ref["distance_m"],
            "reference_mean_inrange_gap_m": ref["mean_inrange_gap_m"],
            "gain_vs_reference": m["mpg"] / ref["mpg"] - 1.0,
            "reference_mpg_in_dp_model": self.model_reference["mpg"],
            "dp_model_bias": self.model_reference["mpg"] / ref["mpg"] - 1.0,
            "value_g": sol.value_g,
            "max_corridor_violation_m": sol.max_corridor_violation_m,
            "filter": self.reference.filter, "ecbf_gains": list(self.ecbf_gains),
            "ecbf_constraint": self.problem.ecbf_gains is not None,
            "max_ecbf_violation_mps2": sol.max_ecbf_violation_mps2 if
            self.problem.ecbf_gains is not None else None,
            "margin_z0_m": self.problem.margin_z0_m, "margin_ref_m": self.problem.margin_ref_m,
            "grid": sol.grid.as_dict(), "stages": len(sol.accel_mps2),
            "states_x_controls": sol.states_x_controls,
            "dp_rate_per_s": sol.states_x_controls / max(sol.wall_s, 1e-9),
        }
        r = self.resim_summary
        if r is not None:
            z = self.resim_trace["gap"] if self.resim_trace is not None else None
            behind = _behind_reference(self) if z is not None else math.nan
            out.update({
                "resimulated_mpg": r["mpg"], "resimulated_violations": int(r["violations"]),
                "resimulated_vs_dp": r["mpg"] / m["mpg"] - 1.0,
                "resimulated_fuel_kg": r["fuel_kg"], "resimulated_distance_m": r["distance_m"],
                "resimulated_min_gap_m": r["min_gap_m"],
                "resimulated_mean_inrange_gap_m": r["mean_inrange_gap_m"],
                "resimulated_interventions": int(r["interventions"]),
                "resimulated_collisions": int(r["collisions"]),
                "resimulated_max_behind_reference_m": behind,
                "resimulated_max_speed_over_v_set_mps":
                    float(np.max(self.resim_trace["v_host"]) - self.scenario.v_set_mps)
                    if self.resim_trace is not None else math.nan,
            })
        else:
            out.update({"resimulated_mpg": None, "resimulated_violations": None})
        e = self.resim_behind_ecbf
        if e is not None:
            out.update({"ecbf_resimulated_mpg": e["mpg"],
                        "ecbf_resimulated_vs_dp": e["mpg"] / m["mpg"] - 1.0,
                        "ecbf_resimulated_interventions": int(e["interventions"]),
                        "ecbf_resimulated_violations": int(e["violations"])})
        out["wall_s"] = self.wall.get("total", math.nan)
        out["wall_breakdown_s"] = dict(self.wall)
        return _clean(out)


def _dense_gap(res: BoundResult, sol: BoundSolution) -> np.ndarray:
    """The plan's gap after every 0.1 s physics step (the env's integrator, exact)."""
    p = res.problem
    dt = p.dt_sim_s
    n_sub = int(round(sol.grid.dt_s / dt))
    s = np.arange(1, n_sub + 1)
    x = (sol.x_m[:-1, None] + sol.v_mps[:-1, None] * s * dt
         + sol.accel_mps2[:, None] * dt * dt * s * (s + 1) / 2.0).reshape(-1)
    t = (sol.time_s[:-1, None] + s * dt).reshape(-1)
    cycle = res.cycle if res.cycle is not None else load_cycle(res.scenario.cycle)
    lead = cycle.position(t) + _fixed(res.scenario.initial_gap_m)
    return lead - x


def _behind_reference(res: BoundResult) -> float:
    """Largest z - z_ref of the re-simulation at the agent steps (> 0: behind the reference)."""
    assert res.resim_trace is not None
    z = res.resim_trace["gap"]
    zr = res.reference.gap_m[1:]
    k = min(len(z), len(zr))
    return float(np.max(z[:k] - zr[:k]))


def _clean(obj: Any) -> Any:
    """Strict JSON: NaN and infinities become null, numpy scalars plain numbers."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.integer, bool, np.bool_)):
        return obj.item() if isinstance(obj, np.generic) else obj
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def make_scenario(scenario: str | Scenario | None = None, *, cycle: str | None = None,
                  **overrides: Any) -> tuple[Scenario, str]:
    """A scenario by name (or object) with overrides; `cycle` alone starts from
    highway-eval's conditions (as `safeacc evaluate --cycle` does)."""
    env = TruckACCEnv(scenario if scenario is not None else "highway-eval", cycle=cycle,
                      **{k: v for k, v in overrides.items() if v is not None})
    name = cycle if cycle else (scenario if isinstance(scenario, str) else "custom")
    return env.scenario, str(name)


def compute_bound(scenario: str | Scenario, reference: str | Path | Controller = "pid",
                  grid: Grid | None = None, *, filter_name: str | None = None,
                  margin_z0_m: float = 1.0, margin_ref_m: float = 0.0, resim: bool = True,
                  omega: float = 0.5, progress: Progress | None = None,
                  scenario_name: str | None = None,
                  ecbf_gains: tuple[float, float] = (K1, K2),
                  truck: str | None = None) -> BoundResult:
    """The fuel-optimal bound on one scenario: run the reference, solve the DP on its
    corridor, price the reference in the DP's model, re-simulate the optimum in the env.

    The bound is the optimum of the env the reference drives: `filter_name` None takes the
    reference's usual setting (PID unfiltered, RL behind the ECBF); with 'ecbf' the DP also
    honours the filter's condition and the re-simulation runs behind the filter. A plant bound
    (no filter) is also re-simulated behind the ECBF filter, as a diagnostic of what the
    filter leaves of it (`ecbf_resimulated_*`). `ecbf_gains` (k1, k2) are the filter's
    wherever it runs: the reference's env, the DP's condition, the re-simulations. `truck` (a
    preset or JSON file; None: an RL reference's own, else the shipped preset) is the truck of
    all three: the reference, the DP's model and the re-simulations."""
    t0 = time.perf_counter()
    if isinstance(scenario, str):
        scenario_name = scenario_name or scenario
        scenario = get_scenario(scenario)
    check_scenario(scenario)
    check_filter_name(filter_name)  # before the reference runs (a Controller object too)
    if not (isinstance(omega, (int, float)) and math.isfinite(omega) and omega > 0):
        raise ConfigError(f"omega (the re-simulation tracker's gain) must be finite and > 0, "
                          f"got {omega!r}")
    if not all(math.isfinite(k) and k > 0 for k in ecbf_gains):
        raise ConfigError(f"ECBF gains must be finite and > 0, got k1={ecbf_gains[0]}, "
                          f"k2={ecbf_gains[1]}")
    grid = grid or Grid()
    grid.validate_steps()  # what needs no reference is refused before the reference runs
    check_margins(margin_z0_m, margin_ref_m)
    wall: dict[str, float] = {}
    ref = run_reference(scenario, reference, filter_name, ecbf_gains, truck)
    wall["reference"] = time.perf_counter() - t0
    ecbf = ref.filter == "ecbf"
    problem = build_problem(scenario, ref, grid, margin_z0_m=margin_z0_m,
                            margin_ref_m=margin_ref_m, ecbf_gains=ecbf_gains,
                            truck=TruckModel(load_truck(ref.truck)))
    t1 = time.perf_counter()
    sol = solve(problem, grid, progress)
    wall["dp"] = time.perf_counter() - t1
    model_ref = price_trajectory(problem.truck, ref.v_mps, ref.period_s, problem.mass_kg,
                                 problem.grade, problem.dt_sim_s, problem.gear_every)
    model_ref["mpg"] = float(problem.truck.mpg(ref.summary["distance_m"], model_ref["fuel_g"]))
    summary = trace = behind_filter = None
    if resim:
        t2 = time.perf_counter()
        summary, trace = resimulate(scenario, sol, omega=omega, ecbf=ecbf,
                                    ecbf_gains=ecbf_gains, truck=ref.truck)
        wall["resim"] = time.perf_counter() - t2
        if not ecbf:
            t3 = time.perf_counter()
            behind_filter, _ = resimulate(scenario, sol, omega=omega, ecbf=True,
                                          ecbf_gains=ecbf_gains, truck=ref.truck)
            wall["resim_ecbf"] = time.perf_counter() - t3
    wall["total"] = time.perf_counter() - t0
    return BoundResult(scenario_name or "custom", scenario, ref, problem, sol, model_ref,
                       summary, trace, behind_filter, wall, load_cycle(scenario.cycle),
                       (float(ecbf_gains[0]), float(ecbf_gains[1])))
