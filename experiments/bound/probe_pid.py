"""Probe: PID on the eval scenarios, with and without the ECBF filter (interventions), timing."""
import time

from safeacc.controllers.pid import PIDController
from safeacc.envs import TruckACCEnv
from safeacc.rollout import run_episode
from safeacc.safety import SafetyFilter

for sc in ("highway-eval", "urban-eval"):
    for filt in (False, True):
        env = TruckACCEnv(sc)
        if filt:
            env = SafetyFilter(env)
        t0 = time.perf_counter()
        s, tr = run_episode(env, PIDController(env.unwrapped))
        print(sc, "ecbf" if filt else "none",
              f"mpg {s['mpg']:.4f} gap {s['mean_inrange_gap_m']:.2f}"
              f" min {s['min_gap_m']:.2f} int {s['interventions']} steps {s['steps']}"
              f" dist {s['distance_m']:.1f} vmax {tr['v_host'].max():.3f}"
              f" wall {time.perf_counter() - t0:.2f}s")
