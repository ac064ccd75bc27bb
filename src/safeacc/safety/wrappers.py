"""Gymnasium wrappers that install a barrier filter in a `TruckACCEnv` or `TruckACCVecEnv`.

The filter itself runs inside the env at every physics step and the env reports it in
info["safety"] (`safeacc.safety.barriers.StepTally`): proposed_torque_nm, applied_torque_nm
(mean over the physics steps), intervened (any step), interventions (physics steps where the
applied torque differs from the proposal clipped to [T_min, T_max], or it was NaN/inf),
infeasible (count), h (min barrier value), bound_nm (last), feasible (all steps),
applied_action (the mean applied torque in action units), physics_steps, barrier. The same can
be had without a wrapper: `TruckACCEnv(..., filter="ecbf")`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym

from safeacc.constants import K1, K2
from safeacc.errors import ConfigError
from safeacc.safety.barriers import BarrierFilter, FilterResult, make_filter

if TYPE_CHECKING:  # at run time the envs import the safety package, so not the other way
    from safeacc.envs.acc import TruckACCEnv
    from safeacc.envs.vector import TruckACCVecEnv


def _filter_for(base: Any, k1: float, k2: float, barrier: str, z0_m: float | None,
                kwargs: dict[str, Any]) -> BarrierFilter:
    core = getattr(base, "core", None)
    if core is None or not hasattr(base, "torque_filter"):
        raise ConfigError("a safety wrapper needs a TruckACCEnv or TruckACCVecEnv")
    return make_filter(barrier, core.truck, core.z0 if z0_m is None else z0_m, k1, k2, **kwargs)


class SafetyFilter(gym.Wrapper):
    """Installs `make_filter(barrier, ...)` as the env's filter (see the module docstring)."""

    def __init__(self, env: gym.Env, k1: float = K1, k2: float = K2, barrier: str = "ecbf",
                 z0_m: float | None = None, **barrier_kwargs: Any) -> None:
        super().__init__(env)
        self.filter = _filter_for(env.unwrapped, k1, k2, barrier, z0_m, barrier_kwargs)
        self.barrier = barrier
        self._base().torque_filter = self.filter

    def _base(self) -> TruckACCEnv:
        """The wrapped TruckACCEnv (`_filter_for` has checked it has a core and a filter hook)."""
        return cast("TruckACCEnv", self.env.unwrapped)

    @property
    def records(self) -> list[FilterResult]:
        """The filter's results at each physics step of the last env step."""
        return self._base().core.step_results

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._base().torque_filter = self.filter
        return self.env.reset(**kwargs)


class SafetyFilterVec(gym.vector.VectorWrapper):
    """The same for `TruckACCVecEnv`: one batched filter call per physics step for all rows
    (physics steps after a row's collision are not counted)."""

    def __init__(self, env: gym.vector.VectorEnv, k1: float = K1, k2: float = K2,
                 barrier: str = "ecbf", z0_m: float | None = None,
                 **barrier_kwargs: Any) -> None:
        super().__init__(env)
        self.filter = _filter_for(env.unwrapped, k1, k2, barrier, z0_m, barrier_kwargs)
        self.barrier = barrier
        base = cast("TruckACCVecEnv", env.unwrapped)  # checked by _filter_for
        self.core = base.core
        base.torque_filter = self.filter

    @property
    def records(self) -> list[FilterResult]:
        """The filter's results at each physics step of the last env step."""
        return self.core.step_results
