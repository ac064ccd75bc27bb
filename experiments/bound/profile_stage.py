"""Profile: wall time of the backward stages alone (no tables, no forward), per variant."""
import sys
import time

import numpy as np

from safeacc.bound import Grid, build_problem, run_reference
from safeacc.bound import dp as dpm
from safeacc.envs import get_scenario

sc = get_scenario(sys.argv[1] if len(sys.argv) > 1 else "urban-eval")
ref = run_reference(sc)
g = Grid()
p = build_problem(sc, ref, g, ecbf=False)
tab = dpm.StageTables(p, g)
top = np.maximum(dpm.reachable_cap(p, tab) + 2 + 4 * g.dd_m, 0)
sizes = [dpm._n_nodes(x, g.dd_m) for x in top]
for block in (8, 16, 24, 48, 200):
    dpm._Kernel.BLOCK = block
    kern = dpm._Kernel(p, g, tab)
    value = np.zeros((tab.nv, sizes[-1]), dtype=np.float32)
    t0 = time.perf_counter()
    for s in range(p.n_stages - 1, -1, -1):
        value = kern.stage(s, sizes[s], value)
        value -= value.min()
    dt = time.perf_counter() - t0
    work = sum(sizes[s] for s in range(p.n_stages)) * kern.work_per_node
    print(f"block {block:3d}: {dt:.2f} s  work {work / 1e6:.0f} M  {work / dt / 1e6:.0f} M/s")
