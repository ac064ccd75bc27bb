"""The reference controller whose run defines the bound's corridor z0 <= z <= z_ref(t).

A reference is any controller driving `TruckACCEnv` on the bound's scenario: the PID by default
(unfiltered, as `safeacc evaluate --controller pid` runs it), `rl-ecbf` (the shipped policy
behind the ECBF filter) or a checkpoint path (an HMPO policy, behind the ECBF filter), or any
object with the `Controller` protocol. The reference's filter is the bound's env: the bound
is the optimum of the env the reference drives (docs/bound.md). Its run gives x_ref(t) (host
position) and z_ref(t) (gap) at every agent step, plus its own metrics (the MPG the bound is
compared with).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from safeacc.constants import K1, K2
from safeacc.controllers import Controller
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.scenarios import Scenario
from safeacc.errors import ConfigError
from safeacc.rollout import run_episode

RL_NAMES = ("rl-ecbf",)


def env_filter(filt: str, ecbf_gains: tuple[float, float] = (K1, K2)) -> Any:
    """The env's `filter` argument for a filter name: None, or the ECBF with `ecbf_gains`."""
    check_filter_name(filt)
    if filt == "none":
        return None
    return {"barrier": "ecbf", "k1": float(ecbf_gains[0]), "k2": float(ecbf_gains[1])}


def check_filter_name(filter_name: str | None) -> None:
    """The bound's filter is 'none', 'ecbf' or None (the reference's usual one)."""
    if filter_name not in (None, "none", "ecbf"):
        raise ConfigError(f"reference filter must be 'none' or 'ecbf', got '{filter_name}'")


@dataclass(frozen=True)
class ReferenceRun:
    """One reference episode sampled at the agent steps (index 0 = the reset state).

    `x_m` is the host's position, `gap_m` its gap to the lead, `v_mps` its speed; `summary`
    holds the env's episode metrics (`mpg`, `fuel_kg`, ...) and `trace` the per-step trace of
    `run_episode` (for plots)."""

    name: str
    filter: str
    period_s: float
    time_s: np.ndarray
    x_m: np.ndarray
    gap_m: np.ndarray
    v_mps: np.ndarray
    summary: dict[str, Any]
    trace: dict[str, np.ndarray] = field(repr=False)
    truck: str = "clemson_amt"  # the env's `truck` keyword: the bound's DP and re-simulation's

    @property
    def duration_s(self) -> float:
        """Length of the reference's episode [s]."""
        return float(self.time_s[-1])

    def _index(self, times: np.ndarray) -> np.ndarray:
        k = np.rint(np.asarray(times, dtype=float) / self.period_s).astype(np.int64)
        if np.any(np.abs(k * self.period_s - times) > 1e-6) or k.min() < 0 \
                or k.max() >= len(self.time_s):
            raise ConfigError(f"reference {self.name} is sampled every {self.period_s:g} s "
                              f"over {self.duration_s:g} s: stage times must be multiples of it")
        return k

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_ref, z_ref) at times that are multiples of the agent period (exact lookup)."""
        k = self._index(times)
        return self.x_m[k], self.gap_m[k]

    def sample_speed(self, times: np.ndarray) -> np.ndarray:
        """The reference's speed at times that are multiples of the agent period."""
        return self.v_mps[self._index(times)]


def reference_checkpoint(reference: str | Path) -> Path:
    """The policy file of an RL reference: a shipped name (`rl-ecbf`) or a checkpoint path
    (ConfigError for anything else; the PID has none)."""
    from safeacc.evaluate import resolve_checkpoint

    name = str(reference)
    if name not in RL_NAMES and not Path(name).is_file():
        raise ConfigError(f"unknown reference '{name}': pid, rl-ecbf or a checkpoint file")
    path = resolve_checkpoint(name if name in RL_NAMES else "rl",
                              None if name in RL_NAMES else name)
    assert path is not None  # an RL controller always has one
    return path


def reference_controller(reference: str | Path, scenario: Scenario,
                         filter_name: str | None = None,
                         ecbf_gains: tuple[float, float] = (K1, K2),
                         truck: str | None = None) -> tuple[Any, Controller, str]:
    """(env to drive, controller, filter name) for a reference given by name or checkpoint.

    By default `pid` runs unfiltered (its standard evaluation), `rl-ecbf` and a checkpoint path
    behind the ECBF filter with `ecbf_gains` (k1, k2), the gains the DP's condition and its
    re-simulation use too, whatever filter a checkpoint was trained with (`safeacc evaluate`
    takes a checkpoint's own); `filter_name` ('ecbf' or 'none') overrides that. An RL
    reference's env has the action map and truck its policy was trained with; `truck` (a
    preset or JSON file) replaces the truck (the PID's default: the shipped preset)."""
    name = str(reference)
    check_filter_name(filter_name)
    if name == "pid":
        from safeacc.controllers.pid import PIDController

        filt = filter_name or "none"
        env = TruckACCEnv(scenario, filter=env_filter(filt, ecbf_gains),
                          truck=truck or "clemson_amt")
        return env, PIDController(env), filt
    from safeacc.evaluate import make_controller, policy_env_kwargs

    path = reference_checkpoint(name)
    filt = filter_name or "ecbf"
    env = TruckACCEnv(scenario, filter=env_filter(filt, ecbf_gains),
                      **policy_env_kwargs(path, {"truck": truck}))
    return env, make_controller("rl", env, path), filt


def run_reference(scenario: Scenario, reference: str | Path | Controller = "pid",
                  filter_name: str | None = None,
                  ecbf_gains: tuple[float, float] = (K1, K2),
                  truck: str | None = None) -> ReferenceRun:
    """Run the reference on `scenario` (deterministic: no lead noise) and sample its corridor.

    `filter_name` ('none' or 'ecbf') puts the reference behind the ECBF filter or not; None
    is the reference's usual setting (see `reference_controller`; a `Controller` object
    runs unfiltered); `ecbf_gains` (k1, k2) are the filter's; `truck` the truck driven (None:
    an RL reference's own, else the shipped preset)."""
    if isinstance(reference, (str, Path)):
        env, ctrl, filt = reference_controller(reference, scenario, filter_name, ecbf_gains,
                                               truck)
        name = str(reference)
    else:
        filt = filter_name or "none"
        env = TruckACCEnv(scenario, filter=env_filter(filt, ecbf_gains),
                          truck=truck or "clemson_amt")
        ctrl, name = reference, type(reference).__name__
    base = cast(TruckACCEnv, env.unwrapped)
    rows: list[tuple[float, float, float]] = []
    summary, trace = run_episode(env, ctrl, seed=0,
                                 on_step=lambda i: rows.append(
                                     (i["time_s"], i["distance_m"], i["collision"])))
    if summary["collisions"]:
        raise ConfigError(f"reference {name} collided with the lead: it gives no corridor")
    period = base.n_sub * base.dt
    t = np.concatenate([[0.0], [r[0] for r in rows]])
    x = np.concatenate([[0.0], np.cumsum([r[1] for r in rows])])
    gap = np.concatenate([[float(cast(float, scenario.initial_gap_m))], trace["gap"]])
    probe = TruckACCEnv(scenario, truck=base.core.truck_name)  # run_episode's reset state
    probe.reset(seed=0)
    v = np.concatenate([[probe.v], trace["v_host"]])
    return ReferenceRun(name, filt, period, t, x, gap, v, summary, trace, base.core.truck_name)
