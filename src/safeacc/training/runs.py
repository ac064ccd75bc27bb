"""A run directory's plan: settings, agent, loop and envs from options, or, to resume, from its
config.json, refusing any option that would change what the run learns."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from safeacc.agents.config import HMPOConfig
from safeacc.envs.scenarios import get_scenario
from safeacc.errors import ConfigError
from safeacc.io import check_output_dir
from safeacc.settings import parse_float_overrides, parse_override
from safeacc.training.config import (
    MAX_SEED,
    PROFILES,
    RUNTIME_KEYS,
    LoopConfig,
    RunSettings,
)
from safeacc.training.envspec import EnvSpec
from safeacc.training.progress import list_checkpoints


@dataclass
class RunPlan:
    """Everything a Trainer needs."""

    out: Path
    settings: RunSettings
    agent: HMPOConfig
    loop: LoopConfig
    env: EnvSpec
    resume: bool


def _apply_sets(agent: HMPOConfig, loop: LoopConfig, sets: Sequence[str]
                ) -> tuple[HMPOConfig, LoopConfig]:
    changes: dict[type, dict[str, object]] = {HMPOConfig: {}, LoopConfig: {}}
    for text in sets:
        cls, key, value = parse_override(text, (HMPOConfig, LoopConfig))
        changes[cls][key] = value
    return agent.replace(**changes[HMPOConfig]), loop.replace(**changes[LoopConfig])


def plan_run(out: str | Path, *, resume: bool = False, safety: str | None = None,
             profile: str | None = None, seed: int | None = None,
             scenarios: Sequence[str] | None = None, steps: int | None = None,
             checkpoint_every: int | None = None, sets: Sequence[str] = (),
             reward: str | None = None, reward_sets: Sequence[str] = (),
             filter_sets: Sequence[str] = (), gear_dwell_s: float | None = None,
             shift: str | None = None, action_map: str | None = None,
             obs_extras: Sequence[str] | None = None, truck: str | None = None) -> RunPlan:
    """A new run from a profile and overrides, or (`resume`) the run in `out` as it was
    started, with only the number of steps, the checkpoint period and the runtime keys
    (torch_threads, log_every, keep_checkpoints) allowed to change."""
    out = check_output_dir(out, "run directory")
    if scenarios is not None:
        scenarios = tuple(x.strip() for x in scenarios)
        if not scenarios or not all(scenarios):
            raise ConfigError(f"--scenario: empty scenario name in {','.join(scenarios)!r} "
                              "(give one or more names separated by commas)")
    for what, count, low in (("--seed", seed, 0), ("--steps", steps, 1),
                             ("--checkpoint-every", checkpoint_every, 1)):
        if count is not None and (isinstance(count, bool) or not isinstance(count, int)
                                  or count < low):
            raise ConfigError(f"{what} must be an integer >= {low}, got {count!r}")
    if seed is not None and seed > MAX_SEED:  # torch's generators take signed 64-bit seeds
        raise ConfigError(f"--seed must be at most {MAX_SEED}, got {seed}")
    saved_path = out / "config.json"
    weights = parse_float_overrides(reward_sets, "--reward-set")
    filt = parse_float_overrides(filter_sets, "--filter-set")
    if resume:
        if not saved_path.is_file():
            raise ConfigError(f"--resume: {out} holds no training run (no config.json)")
        try:
            saved = json.loads(saved_path.read_text())
            settings = RunSettings.from_dict(saved["run"])
            agent = HMPOConfig.from_dict(saved["agent"])
            loop = LoopConfig.from_dict(saved["loop"])
            env = EnvSpec.from_block(saved["env"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{saved_path}: unreadable run config ({exc})") from None
        rebuilt = env.block()
        if rebuilt != saved["env"]:
            keys = sorted(k for k in set(rebuilt) | set(saved["env"])
                          if rebuilt.get(k) != saved["env"].get(k))
            raise ConfigError(f"--resume: the envs of {saved_path} would be built differently "
                              f"now ({', '.join(keys)} changed, e.g. the truck preset file)")
        given = {"safety": safety, "profile": profile, "seed": seed,
                 "scenarios": tuple(scenarios) if scenarios else None}
        for key, value in given.items():
            if value is not None and value != getattr(settings, key):
                raise ConfigError(f"--resume: --{key.rstrip('s')} {value} differs from the "
                                  f"run's {getattr(settings, key)}")
        if reward is not None and reward != env.reward:
            raise ConfigError(f"--resume: --reward {reward} differs from the run's {env.reward}")
        if gear_dwell_s is not None and float(gear_dwell_s) != env.gear_dwell_s:
            raise ConfigError(f"--resume: --gear-dwell {gear_dwell_s:g} differs from the run's "
                              f"{env.gear_dwell_s:g}")
        if shift is not None and shift != env.shift:
            raise ConfigError(f"--resume: --shift {shift} differs from the run's {env.shift}")
        if action_map is not None and action_map != env.action_map:
            raise ConfigError(f"--resume: --action-map {action_map} differs from the run's "
                              f"{env.action_map}")
        if truck is not None and truck != env.truck:
            raise ConfigError(f"--resume: --truck {truck} differs from the run's {env.truck}")
        if obs_extras is not None and tuple(obs_extras) != env.obs_extras:
            raise ConfigError(f"--resume: --obs-extras {','.join(obs_extras)} differs from the "
                              f"run's {','.join(env.obs_extras) or 'none'}")
        for what, asked, have in (("--reward-set", weights, env.reward_weights),
                                  ("--filter-set", filt, env.filter or {})):
            for k, v in asked.items():
                if have.get(k) != v:
                    raise ConfigError(f"--resume: {what} {k}={v:g} differs from the run's "
                                      f"{have.get(k)}")
        if sets:
            new_agent, new_loop = _apply_sets(agent, loop, sets)
            changed = {k for k, v in new_loop.to_dict().items() if loop.to_dict()[k] != v}
            if new_agent != agent or changed - RUNTIME_KEYS:
                raise ConfigError("--resume: --set can change only "
                                  f"{', '.join(sorted(RUNTIME_KEYS))} of an existing run")
            loop = new_loop
        if steps is not None:
            settings.steps = steps
        if checkpoint_every is not None:
            settings.checkpoint_every = checkpoint_every
        return RunPlan(out, settings, agent, loop, env, True)

    if out.exists() and (saved_path.exists() or list_checkpoints(out)):
        raise ConfigError(f"{out} already holds a training run; pass --resume to continue it "
                          "or choose another --out")
    profile_name = profile or "quick"
    prof = PROFILES[profile_name]
    names = tuple(x.strip() for x in scenarios) if scenarios else prof.scenarios
    for name in names:
        get_scenario(name)  # UnknownNameError names the known ones
    agent, loop = _apply_sets(*prof.configs(), sets)
    settings = RunSettings(
        safety=safety or "ecbf", scenarios=names, profile=profile_name,
        steps=steps or prof.steps, seed=seed if seed is not None else 0,
        checkpoint_every=checkpoint_every or prof.checkpoint_every)
    env = EnvSpec.for_run(settings.safety, names, reward, weights, filt, gear_dwell_s or 0.0,
                          shift or "agent", action_map or "truck", tuple(obs_extras or ()),
                          truck or "clemson_amt")
    env.block()  # builds each env once: a bad weight or filter setting fails here
    return RunPlan(out, settings, agent, loop, env, False)
