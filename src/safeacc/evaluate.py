"""Evaluate a controller on a scenario or cycle: the controllers by name, the evaluation env,
and one call that returns the paper's metrics (`safeacc evaluate` is its command line)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from safeacc.controllers import Controller
from safeacc.cycles import load_cycle
from safeacc.envs.acc import TruckACCEnv
from safeacc.errors import ConfigError
from safeacc.pretrained import RL_CONTROLLERS
from safeacc.rollout import run_episode

CONTROLLER_NAMES = ("pid", "rl", *RL_CONTROLLERS)


def default_filter(controller: str, checkpoint: str | Path | None = None) -> Any:
    """The safety filter a controller is evaluated with unless told otherwise: a checkpoint's
    own (its env block's filter and settings, e.g. gains trained with, or none for reward
    shaping); for older checkpoints by name, ECBF for the RL policies (rl, rl-ecbf...), none
    for the PID and reward shaping."""
    if checkpoint is not None:
        from safeacc.agents.checkpoint import load_checkpoint
        from safeacc.errors import CheckpointError

        env = load_checkpoint(checkpoint).get("env")
        if isinstance(env, Mapping) and "filter" in env:
            filt = env["filter"]
            if filt is not None and not isinstance(filt, Mapping):
                raise CheckpointError(f"{checkpoint}: env block filter must be a mapping or "
                                      f"null, got {filt!r}")
            return None if filt is None else dict(filt)
    return "ecbf" if controller.startswith("rl") and controller != "rl-reward-shaping" else None


def resolve_checkpoint(name: str, checkpoint: str | Path | None = None) -> Path | None:
    """The policy file a controller runs: None for the PID, the given one, or the shipped one
    of `rl-ecbf` / `rl-ecbf-eco` / `rl-reward-shaping`."""
    if name not in CONTROLLER_NAMES:
        raise ConfigError(f"unknown controller '{name}' (known: {', '.join(CONTROLLER_NAMES)})")
    if name == "pid":
        if checkpoint is not None:
            raise ConfigError("--checkpoint is for the rl controllers; the pid controller "
                              "takes none")
        return None
    if checkpoint is None and name == "rl":
        raise ConfigError("--controller rl needs --checkpoint PATH (a train run's policy.pt or "
                          "checkpoint_*.pt)")
    from safeacc.pretrained import default_checkpoint

    return Path(checkpoint) if checkpoint is not None else default_checkpoint(name)


def override_env_kwargs(base: Mapping[str, Any], overrides: Mapping[str, Any] | None
                        ) -> dict[str, Any]:
    """Env keyword arguments `base` (e.g. a policy's own settings) with `overrides` on top.
    The economy gearbox replaces the agent's shifts, so overriding the shift with it drops a
    gear dwell of `base` (which held the agent's downshifts) unless the overrides set one."""
    over = dict(overrides or {})
    out = dict(base)
    if over.get("shift") == "economy" and "gear_dwell_s" not in over:
        out.pop("gear_dwell_s", None)
    return {**out, **over}


def policy_env_kwargs(checkpoint: str | Path | None,
                      overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The env settings a policy must be evaluated with, from its checkpoint's env block: the
    torque action map it was trained with ("fixed" for policies from before the block) and
    its gear dwell and shift mode (part of the controller it learned to be, like the PID's
    hunting guard and fuel-optimal gear choice), then `overrides` on top. Overriding the shift
    with the economy gearbox drops the policy's own dwell (it held the agent's shifts) unless
    the overrides set one (`override_env_kwargs`)."""
    over = {k: v for k, v in (overrides or {}).items() if v is not None}
    own = {} if checkpoint is None else checkpoint_env_kwargs(
        checkpoint, check_truck="truck" not in over)
    return override_env_kwargs(own, over)


def checkpoint_truck(checkpoint: str | Path, record: Any) -> str:
    """The `truck` keyword of the truck a checkpoint's env block records (a preset name or a
    file), a file reloaded and compared by sha256: one that is gone or has changed since
    training is a CheckpointError, not a policy silently driven on another truck. A preset is
    the package's own (its text may change with the package, as the physics code may)."""
    from safeacc.errors import CheckpointError, ConfigError, SafeACCError
    from safeacc.truck import TRUCK_PRESETS, load_truck

    if not (isinstance(record, Mapping) and isinstance(record.get("name"), str)):
        raise CheckpointError(f"{checkpoint}: env block truck must name a truck, got {record!r}")
    name, sha = record["name"], record.get("sha256")
    if name in TRUCK_PRESETS:
        return name
    try:
        now = load_truck(name).sha256
    except ConfigError as exc:  # there, but refused (by a newer, stricter loader too)
        raise CheckpointError(f"{checkpoint}: trained on truck {name}, which is refused "
                              f"now: {exc}") from None
    except SafeACCError:
        now = None
    if now is None or (sha and now != sha):
        why = "is not there" if now is None else f"now has sha256 {now[:12]}"
        raise CheckpointError(f"{checkpoint}: trained on truck {name} (sha256 {str(sha)[:12]}), "
                              f"which {why} (restore the file; evaluate --truck drives the "
                              "policy on another truck)")
    return name


def checkpoint_env_kwargs(checkpoint: str | Path, check_truck: bool = True) -> dict[str, Any]:
    """The action map, gear dwell, shift mode, observation extras and truck (with
    `check_truck`, see `checkpoint_truck`; otherwise left out) a checkpoint's env block
    records, checked: a value no env accepts is a CheckpointError naming the file, not a
    traceback later."""
    from safeacc.agents.checkpoint import load_checkpoint
    from safeacc.envs.actions import ACTION_MAPS
    from safeacc.envs.core import SHIFT_MODES
    from safeacc.envs.observation import check_extras
    from safeacc.errors import CheckpointError, ConfigError

    env = load_checkpoint(checkpoint).get("env") or {}
    if not isinstance(env, Mapping):
        raise CheckpointError(f"{checkpoint}: its env block is not a mapping")
    action_map, shift = env.get("action_map", "fixed"), env.get("shift", "agent")
    dwell = env.get("gear_dwell_s") or 0.0
    for key, value, known in (("action_map", action_map, ACTION_MAPS),
                              ("shift", shift, SHIFT_MODES)):
        if value not in known:
            raise CheckpointError(f"{checkpoint}: env block {key} {value!r} is not one of "
                                  f"{', '.join(known)}")
    if isinstance(dwell, bool) or not isinstance(dwell, (int, float)) or not (
            np.isfinite(dwell) and dwell >= 0):
        raise CheckpointError(f"{checkpoint}: env block gear_dwell_s must be a number >= 0 s, "
                              f"got {dwell!r}")
    try:
        extras = check_extras(env.get("obs_extras") or ())
    except (ConfigError, TypeError) as exc:
        raise CheckpointError(f"{checkpoint}: env block obs_extras: {exc}") from None
    truck = checkpoint_truck(checkpoint, env["truck"]) if check_truck and "truck" in env else ""
    return {"action_map": str(action_map), **({"gear_dwell_s": float(dwell)} if dwell else {}),
            **({"truck": truck} if truck and truck != "clemson_amt" else {}),
            **({"shift": str(shift)} if shift != "agent" else {}),
            **({"obs_extras": extras} if extras else {})}


def make_controller(name: str, env: Any, checkpoint: str | Path | None = None) -> Controller:
    """A controller by name for `env`: the PID, `rl` (a checkpoint) or a shipped RL policy
    (`rl-ecbf`, `rl-ecbf-eco`, `rl-reward-shaping`; `checkpoint` replaces the shipped one).
    The env should have the policy's `policy_env_kwargs`."""
    path = resolve_checkpoint(name, checkpoint)
    if path is None:
        from safeacc.controllers.pid import PIDController

        return PIDController(env.unwrapped)
    try:
        import torch

        from safeacc.agents.policy import load_controller
    except ImportError:  # torch missing: only the PID is available
        raise ConfigError(f"controller '{name}' needs PyTorch (pip install torch)") from None
    torch.set_num_threads(1)  # one observation per forward: extra threads only spin
    return load_controller(path, int(env.observation_space.shape[0]))


def make_env(scenario: str | None = None, cycles: Sequence[str] = (), *,
             filter: str | None = None, **overrides: Any) -> TruckACCEnv:
    """The evaluation env: a named scenario, or the cycles joined (on `scenario`'s settings,
    highway-eval by default), with scenario fields overridden (v_set_mps, mass_kg,
    initial_gap_m, grade) and a safety filter (None / "none", "ecbf", "stopping")."""
    kw = {k: v for k, v in overrides.items() if v is not None}
    if kw.get("mass_kg") is not None and not kw["mass_kg"] > 0:
        raise ConfigError(f"--mass must be > 0 kg, got {kw['mass_kg']:g}")
    if cycles:
        if len(cycles) > 1 and any("+" in c and Path(c).is_file() for c in cycles):
            raise ConfigError("a CSV path with '+' in its name can only be the one --cycle "
                              "(the cycles are joined with '+'): rename it")
        joined = "+".join(cycles)
        load_cycle(joined)  # fail early, naming the bad cycle
        env = TruckACCEnv(scenario or "highway-eval", cycle=joined, filter=filter, **kw)
        env.scenario_name = joined
        return env
    if not scenario:
        raise ConfigError("give --scenario NAME or at least one --cycle NAME_OR_CSV")
    return TruckACCEnv(scenario, filter=filter, **kw)


def evaluate(controller: str, env: TruckACCEnv, checkpoint: str | Path | None = None,
             seed: int = 0) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run one episode: (a row of the paper's metrics, labelled with what ran: controller,
    checkpoint and its sha256, the scenario's every setting, filter, gearbox, action map,
    truck and the mass driven (a mass range's draw at the start; `mass_kg_range_driven` when
    it changed within the episode); and the per-step trace)."""
    from safeacc.pretrained import sha256_of

    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    ctrl = make_controller(controller, env, checkpoint)
    masses: list[float] = []  # the mass driven (a range's draw, changes within the episode)
    summary, trace = run_episode(env, ctrl, seed=seed, on_step=lambda info: masses.append(
        float(np.asarray(info["mass_kg"]).ravel()[0])))
    base = cast(TruckACCEnv, env.unwrapped)  # the env itself, or the one a wrapper holds
    sc = base.scenario
    filt = base.core.barrier
    path = resolve_checkpoint(controller, checkpoint)
    row = {"scenario": base.scenario_name, "controller": controller,
           "checkpoint": None if path is None else str(path),
           "checkpoint_sha256": None if path is None else sha256_of(path),
           "scenario_settings": sc.to_dict(), "action_map": base.core.torque_map.kind,
           "filter": filt.name if filt is not None else "none",
           "filter_settings": filt.settings() if filt is not None else {},
           "shift": base.core.shift, "gear_dwell_s": base.core.gear_dwell,
           "truck": {"name": base.core.truck_name, "sha256": base.core.truck.p.sha256},
           "mass_kg": sc.mass_kg if not isinstance(sc.mass_kg, tuple) or not masses
           else masses[0], "seed": seed, **summary}
    if masses and max(masses) > min(masses):
        row["mass_kg_range_driven"] = [min(masses), max(masses)]
    return row, trace
