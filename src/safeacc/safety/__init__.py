"""Safety layer (SPEC 5): barrier filters on the wheel torque, gain certification, stress runs.

`safeacc.safety.ecbf` holds the filter maths (truck model only) and the Gymnasium wrapper
`SafetyFilter`; `certify` implements the paper's Algorithm 1 and a plant-level worst case;
`stress` drives `TruckACCEnv` with a random explorer to count violations.
"""

from safeacc.safety.ecbf import (
    BARRIERS,
    BarrierFilter,
    ECBFFilter,
    FilterResult,
    SafetyFilter,
    SafetyFilterVec,
    StoppingFilter,
    make_filter,
    solve_qp,
)

__all__ = ["BARRIERS", "BarrierFilter", "ECBFFilter", "FilterResult", "SafetyFilter",
           "SafetyFilterVec", "StoppingFilter", "make_filter", "solve_qp"]
