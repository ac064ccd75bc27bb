"""Fuel-optimal bound with perfect preview (SPEC 9): deterministic DP on the truck model.

`compute_bound` runs a reference controller, solves the DP in the corridor it defines
(z0 <= z <= z_ref(t), v <= v_set) and re-simulates the optimum through the real env;
`safeacc bound` is its command line (docs/bound.md).
"""

from safeacc.bound.dp import solve
from safeacc.bound.model import price_trajectory, transition_fuel
from safeacc.bound.problem import BoundProblem, BoundSolution, Grid
from safeacc.bound.reference import ReferenceRun, run_reference
from safeacc.bound.resim import TrajectoryTracker, resimulate
from safeacc.bound.run import BoundResult, build_problem, compute_bound, make_scenario

__all__ = ["BoundProblem", "BoundResult", "BoundSolution", "Grid", "ReferenceRun",
           "TrajectoryTracker", "build_problem", "compute_bound", "make_scenario",
           "price_trajectory", "resimulate", "run_reference", "solve", "transition_fuel"]
