"""Profile: where a backward stage spends its time (urban-eval, default grid)."""
import cProfile
import pstats
import sys

from safeacc.bound import Grid, build_problem, run_reference, solve  # noqa: F401
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
ref = run_reference(sc)
g = Grid()
p = build_problem(sc, ref, g, ecbf=False)
cProfile.run("solve(p, g)", "/tmp/bound.prof")
pstats.Stats("/tmp/bound.prof").sort_stats("tottime").print_stats(14)
