"""Safety layer (SPEC 5): barrier filters on the wheel torque, gain certification, stress runs.

`barriers` (the ECBF, the filter interface and the QP) and `stopping` (the stopping-distance
barrier) are pure maths on the truck model; `wrappers` install a filter in the Gymnasium envs;
`certify` implements the paper's Algorithm 1 and a plant-level worst case; `stress` drives the
env with a random explorer to count violations.

    from safeacc.safety import make_filter, FollowState
    f = make_filter("ecbf", k1=0.2, k2=5.0)
    r = f(state, proposed)  # r.applied_nm, r.feasible, r.intervened
"""

from safeacc.safety.barriers import (
    BARRIERS,
    BarrierFilter,
    ECBFFilter,
    FilterResult,
    FollowState,
    make_filter,
    solve_qp,
)
from safeacc.safety.stopping import StoppingFilter
from safeacc.safety.wrappers import SafetyFilter, SafetyFilterVec

__all__ = ["BARRIERS", "BarrierFilter", "ECBFFilter", "FilterResult", "FollowState",
           "SafetyFilter", "SafetyFilterVec", "StoppingFilter", "make_filter", "solve_qp"]
