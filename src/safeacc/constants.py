"""The paper's numbers and the SPEC's fixed choices, in one place for every module and command.

Anything here is a default: the env, the filters and the commands take each as a parameter.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

# ---------------------------------------------------------------- safety (SPEC 5, paper II)
Z0_M = 5.0  # minimum safe gap z0
K1 = 0.2  # ECBF gain on h = z - z0
K2 = 5.0  # ECBF gain on h' = v_l - v_h
STEP_GUARD_MARGIN_M = 0.02  # margin of the one-step gap guard / stopping barrier

# ---------------------------------------------------------------- sensing and timing (SPEC 2, 4)
SENSOR_RANGE_M = 350.0  # z_sr
DT_SIM_S = 0.1  # physics and filter step
AGENT_PERIOD_S = 0.5  # the agent decides every 5 physics steps

# ---------------------------------------------------------------- reward (SPEC 4, eqs. 17 / 18)
# out of range: w_v, w_f, w_T, w_g; in range: w_z, w_os, w_f, w_T, w_g. The paper's text swaps
# the labels of the two sets; these follow its equations.
PAPER_REWARD_WEIGHTS: Mapping[str, float] = MappingProxyType(
    {"w_v": 0.675, "w_f": 0.175, "w_T": 0.075, "w_g": 0.075, "w_z": 0.325, "w_os": 0.35})
# reward shaping (paper IV): added when the gap falls below z0, and on a collision
SHAPING_VIOLATION_PENALTY = -1.0
SHAPING_COLLISION_PENALTY = -10.0

# ---------------------------------------------------------------- scenarios (SPEC 3, paper IV)
V_SET_URBAN_MPS = 15.0
V_SET_HIGHWAY_MPS = 25.0
EVAL_MASS_KG = 9000.0  # Table 2
EVAL_MASSES_KG = (5000.0, 6000.0, 7000.0, 8000.0, 9000.0, 10000.0)  # Table 3
EVAL_INITIAL_GAP_M = 1500.0

# ---------------------------------------------------------------- plausibility (docs/physics.md)
# What the truck preset and the physics can mean; inputs outside are refused with one line
# (ConfigError / CycleFormatError, exit 2 on the command line).
MASS_TOLERANCE = 0.2  # a mass within the preset's mass range widened by 20 % (4-12 t)
GRADE_MAX = 0.2  # |grade|, rise over run: steeper than any road a truck uses; obs range
V_SET_MAX_MPS = 40.0  # set speed (and a moving start): the truck's top speed is 38-39 m/s
SPEED_MAX_MPS = 60.0  # lead speed samples, certify's v_max (216 km/h)
INITIAL_GAP_MAX_M = 100_000.0  # 100 km: far out of the 350 m sensor range
LEAD_NOISE_MAX_MPS = 5.0  # std of the lead-speed noise (training uses 0.5)
CYCLE_ACCEL_MAX_MPS2 = 10.0  # |slope| of a cycle segment, about 1 g (shipped: 4.08)
CYCLE_DURATION_MAX_S = 86_400.0  # one day (shipped: 765-1874 s)
CYCLE_STEP_MIN_S = 1e-3  # time between samples (shipped: 1 s; lookups have 1e-9 s of slack)
Z0_MAX_M = 1_000.0  # minimum gap, sensor range and certify grids are below these
SENSOR_RANGE_MAX_M = 10_000.0
AGENT_PERIOD_MAX_S = 10.0
GEAR_DWELL_MAX_S = 600.0  # gear_dwell_s: ten minutes is no dwell any gearbox has
# what a safety filter accepts as a state (wider than what the env can produce from plausible
# inputs); any other state gets full braking, reported infeasible (docs/safety.md 1.3)
FILTER_GAP_MAX_M = 1e7  # > INITIAL_GAP_MAX_M + CYCLE_DURATION_MAX_S * SPEED_MAX_MPS
FILTER_SPEED_MAX_MPS = 100.0
FILTER_ACCEL_MAX_MPS2 = 50.0
FILTER_DT_MIN_S = 1e-3  # dt in [FILTER_DT_MIN_S, FILTER_DT_MAX_S], also the env's dt_sim_s
FILTER_DT_MAX_S = 1.0
