"""A sweep's grid: the axes (seeds x safety modes x rewards x truck masses), the settings every
trial shares, read from command-line options or a TOML file, and the trials it expands to."""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safeacc.envs.actions import ACTION_MAPS
from safeacc.envs.core import SHIFT_MODES
from safeacc.envs.observation import check_extras
from safeacc.errors import ConfigError, SafeACCError
from safeacc.training.config import MAX_SEED, PROFILES, SAFETY_MODES
from safeacc.training.envspec import truck_keyword

MAX_TRIALS = 10_000
# TOML keys: the four axes (a value or a list) and the settings every trial shares
AXIS_KEYS = ("seeds", "safety", "reward", "mass_kg")
SHARED_KEYS = ("profile", "steps", "checkpoint_every", "scenario", "set", "reward_set",
               "filter_set", "gear_dwell_s", "shift", "action_map", "obs_extras", "truck")


@dataclass(frozen=True)
class TrialSpec:
    """One training run of a sweep: its axis values and the settings it shares."""

    safety: str
    reward: str
    mass_kg: float | None
    seed: int
    profile: str = "quick"
    steps: int | None = None
    checkpoint_every: int | None = None
    scenarios: tuple[str, ...] | None = None
    sets: tuple[str, ...] = ()
    reward_sets: tuple[str, ...] = ()
    filter_sets: tuple[str, ...] = ()
    dirname: str | None = None  # a run directory name other than `name` (reproduce's layout)
    gear_dwell_s: float = 0.0  # EnvSpec.gear_dwell_s of the run
    shift: str = "agent"  # EnvSpec.shift of the run
    action_map: str = "truck"  # EnvSpec.action_map of the run
    obs_extras: tuple[str, ...] = ()  # EnvSpec.obs_extras of the run
    truck: str = "clemson_amt"  # EnvSpec.truck of the run (a preset or an absolute path)

    @property
    def name(self) -> str:
        """<safety>_<reward>[_m<mass>]_seed<k>: the trial's directory under DIR/trials."""
        mass = "" if self.mass_kg is None else f"_m{self.mass_kg:g}"
        return self.dirname or f"{self.safety}_{self.reward}{mass}_seed{self.seed}"

    @property
    def group(self) -> str:
        """Every axis but the seed: trials of one group are averaged over their seeds."""
        mass = "" if self.mass_kg is None else f"_m{self.mass_kg:g}"
        return f"{self.safety}_{self.reward}{mass}"

    def to_dict(self) -> dict[str, Any]:
        """Plain values (sweep.json, done.json)."""
        return {"name": self.name, "group": self.group, "safety": self.safety,
                "reward": self.reward, "mass_kg": self.mass_kg, "seed": self.seed,
                "profile": self.profile, "steps": self.steps,
                "checkpoint_every": self.checkpoint_every,
                "scenarios": list(self.scenarios) if self.scenarios else None,
                "sets": list(self.sets), "reward_sets": list(self.reward_sets),
                "filter_sets": list(self.filter_sets),
                **({"gear_dwell_s": self.gear_dwell_s} if self.gear_dwell_s else {}),
                **({"shift": self.shift} if self.shift != "agent" else {}),
                **({"action_map": self.action_map} if self.action_map != "truck" else {}),
                **({"obs_extras": list(self.obs_extras)} if self.obs_extras else {}),
                **({"truck": self.truck} if self.truck != "clemson_amt" else {})}


@dataclass(frozen=True)
class Grid:
    """The axes and shared settings of a sweep; `trials()` is their product."""

    seeds: tuple[int, ...] = (0,)
    safety: tuple[str, ...] = ("ecbf",)
    reward: tuple[str | None, ...] = (None,)
    mass_kg: tuple[float | None, ...] = (None,)
    profile: str = "quick"
    steps: int | None = None
    checkpoint_every: int | None = None
    scenario: tuple[str, ...] | None = None
    sets: tuple[str, ...] = ()
    reward_sets: tuple[str, ...] = ()
    filter_sets: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)
    gear_dwell_s: float = 0.0
    shift: str = "agent"
    action_map: str = "truck"
    obs_extras: tuple[str, ...] = ()
    truck: str = "clemson_amt"

    def trials(self) -> list[TrialSpec]:
        """Every combination of the axes, in a fixed order (safety, reward, mass, seed)."""
        n = len(self.seeds) * len(self.safety) * len(self.reward) * len(self.mass_kg)
        if n > MAX_TRIALS:
            raise ConfigError(f"the grid has {n} trials, more than {MAX_TRIALS}")
        out = [TrialSpec(s, effective_reward(s, r), m, k, self.profile, self.steps,
                         self.checkpoint_every, self.scenario, self.sets, self.reward_sets,
                         self.filter_sets, gear_dwell_s=self.gear_dwell_s, shift=self.shift,
                         action_map=self.action_map, obs_extras=self.obs_extras,
                         truck=self.truck)
               for s, r, m, k in itertools.product(self.safety, self.reward, self.mass_kg,
                                                   self.seeds)]
        names = [t.name for t in out]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ConfigError(f"the grid names two trials alike: {', '.join(dup)}")
        return out


def effective_reward(safety: str, reward: str | None) -> str:
    """The reward a run of `safety` trains on (as `safeacc train`: reward shaping turns the
    paper's reward into "shaping"), so that a trial's name says what it learns from."""
    if safety == "reward-shaping" and reward in (None, "paper"):
        return "shaping"
    return reward or "paper"


def _one_line(what: str, text: str) -> ConfigError:
    return ConfigError(f"{what}: {' '.join(text.split())}")


def _list(value: Any, what: str) -> list[Any]:
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if not items:
        raise ConfigError(f"{what}: empty list (give at least one value)")
    if len(set(map(repr, items))) != len(items):
        raise ConfigError(f"{what}: a value is repeated in {items}")
    return items


def _int(value: Any, what: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{what} must be an integer >= {low}, got {value!r}")
    return value


def _strs(value: Any, what: str) -> tuple[str, ...]:
    items = value if isinstance(value, (list, tuple)) else [value]
    if not all(isinstance(x, str) and x.strip() for x in items):
        raise ConfigError(f"{what} must be a string or a list of non-empty strings, got {value!r}")
    return tuple(x.strip() for x in items)


def parse_csv(text: str, what: str) -> list[str]:
    """'a,b,c' -> ['a', 'b', 'c'] (an empty part is an error)."""
    parts = [x.strip() for x in text.split(",")]
    if not all(parts):
        raise ConfigError(f"{what}: empty value in {text!r} (give values separated by commas)")
    return parts


def parse_number_list(text: str, what: str, integer: bool) -> list[Any]:
    """'0,1,2' -> [0, 1, 2] (or floats): the --seeds and --mass options."""
    out: list[Any] = []
    for part in parse_csv(text, what):
        try:
            out.append(int(part) if integer else float(part))
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise ConfigError(f"{what}: '{part}' is not {kind}") from None
    return out


def make_grid(raw: Mapping[str, Any], source: str = "the grid") -> Grid:
    """A Grid from plain values (a TOML table or the options), every key and value checked:
    an unknown key, a wrong type or an unknown name is one ConfigError naming `source`."""
    unknown = sorted(set(raw) - set(AXIS_KEYS) - set(SHARED_KEYS))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)} (known: "
                          f"{', '.join(AXIS_KEYS + SHARED_KEYS)})")
    seeds = tuple(_int(x, f"{source}: seeds", 0) for x in _list(raw.get("seeds", [0]),
                                                                 f"{source}: seeds"))
    if max(seeds) > MAX_SEED:
        raise ConfigError(f"{source}: seeds must be at most {MAX_SEED}, got {max(seeds)}")
    safety = _strs(_list(raw.get("safety", ["ecbf"]), f"{source}: safety"), f"{source}: safety")
    for s in safety:
        if s not in SAFETY_MODES:
            raise ConfigError(f"{source}: unknown safety mode '{s}' (known: "
                              f"{', '.join(SAFETY_MODES)})")
    reward: tuple[str | None, ...] = (None,)
    if "reward" in raw:
        reward = _strs(_list(raw["reward"], f"{source}: reward"), f"{source}: reward")
        from safeacc.envs.reward import VARIANTS

        for r in reward:
            if r not in VARIANTS:
                raise ConfigError(f"{source}: unknown reward '{r}' (known: "
                                  f"{', '.join(VARIANTS)})")
    mass: tuple[float | None, ...] = (None,)
    if "mass_kg" in raw:
        values = _list(raw["mass_kg"], f"{source}: mass_kg")
        for m in values:
            if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m):
                raise ConfigError(f"{source}: mass_kg must be a number or a list of numbers, "
                                  f"got {m!r}")
        mass = tuple(float(m) for m in values)
    profile = raw.get("profile", "quick")
    if not isinstance(profile, str) or profile not in PROFILES:
        raise ConfigError(f"{source}: unknown profile {profile!r} (known: "
                          f"{', '.join(sorted(PROFILES))})")
    steps = raw.get("steps")
    every = raw.get("checkpoint_every")
    scenario = raw.get("scenario")
    sets = {k: _strs(raw[k], f"{source}: {k}") if raw.get(k) not in (None, []) else ()
            for k in ("set", "reward_set", "filter_set")}
    dwell = raw.get("gear_dwell_s", 0.0)
    if isinstance(dwell, bool) or not isinstance(dwell, (int, float)) or not dwell >= 0:
        raise ConfigError(f"{source}: gear_dwell_s must be a number >= 0, got {dwell!r}")
    shift = raw.get("shift", "agent")
    if shift not in SHIFT_MODES:
        raise ConfigError(f"{source}: shift must be one of {', '.join(SHIFT_MODES)}, got "
                          f"{shift!r}")
    action_map = raw.get("action_map", "truck")
    if action_map not in ACTION_MAPS:
        raise ConfigError(f"{source}: action_map must be one of {', '.join(ACTION_MAPS)}, got "
                          f"{action_map!r}")
    extras = raw.get("obs_extras", [])
    if isinstance(extras, str) or not isinstance(extras, (list, tuple)):
        raise ConfigError(f"{source}: obs_extras must be a list of names, got {extras!r}")
    try:
        obs_extras = check_extras(extras)
    except ConfigError as exc:
        raise ConfigError(f"{source}: obs_extras: {exc}") from None
    truck = raw.get("truck", "clemson_amt")
    if not isinstance(truck, str):
        raise ConfigError(f"{source}: truck must be a preset name or a JSON file, got {truck!r}")
    try:  # absolute: a worker of a cluster may run in another working directory
        truck = truck_keyword(truck)
    except SafeACCError as exc:
        raise ConfigError(f"{source}: truck: {exc}") from None
    return Grid(
        seeds, safety, reward, mass, profile,
        None if steps is None else _int(steps, f"{source}: steps", 1),
        None if every is None else _int(every, f"{source}: checkpoint_every", 1),
        None if scenario is None else _strs(scenario, f"{source}: scenario"),
        sets["set"], sets["reward_set"], sets["filter_set"], gear_dwell_s=float(dwell),
        shift=shift, action_map=action_map, obs_extras=obs_extras, truck=truck)


def load_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict (tomllib on Python >= 3.11, tomli before); one-line errors."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"--grid {p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"--grid {p}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise _one_line(f"--grid {p}: not valid TOML", str(exc)) from None
    except (UnicodeDecodeError, OSError) as exc:
        raise _one_line(f"--grid {p}: unreadable", str(exc)) from None


def grid_from_toml(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Grid:
    """The grid of a TOML file (top-level keys: AXIS_KEYS and SHARED_KEYS), with `overrides`
    (options given on the command line too) replacing its keys."""
    raw = {**load_toml(path), **(overrides or {})}
    return make_grid(raw, f"--grid {path}")

