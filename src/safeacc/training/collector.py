"""Experience collection for training: many envs in lockstep, one batched env step (and one
batched filter call per physics step) for all the rows of each training scenario.

Rows are numbered 0..E-1; row r trains on scenario r mod len(scenarios) for the whole run (one
`TruckACCVecEnv` per scenario, autoreset off), and its k-th episode is reset with the seed
`episode_seed(seed, r, k)`, so a run is reproducible and a checkpoint restores every row
exactly (`state_dict`: each env's arrays and RNGs, episode and step counters, running metrics).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from safeacc.agents.replay import _bitgen_state_to_plain
from safeacc.envs.vector import TruckACCVecEnv
from safeacc.errors import CheckpointError, ConfigError
from safeacc.metrics import BatchMetrics
from safeacc.training.envspec import EnvSpec


def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """Reset seed of an env's k-th episode (independent streams, reproducible on resume)."""
    return int(np.random.SeedSequence([seed, env_index, episode]).generate_state(1)[0])


@dataclass
class Finished:
    """An episode that ended in the last step."""

    row: int
    scenario: str
    summary: dict[str, Any]
    terminated: bool
    behaviour: str


@dataclass
class StepBatch:
    """One lockstep step of every row (arrays of length E)."""

    obs: np.ndarray
    gear_mask: np.ndarray
    next_obs: np.ndarray
    next_gear_mask: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    applied_action: np.ndarray  # mean applied torque in action units (= proposal unfiltered)
    intervened: np.ndarray
    finished: list[Finished] = field(default_factory=list)


class Collector:
    """The training envs of a run and the state of every row's episode."""

    def __init__(self, spec: EnvSpec, scenarios: tuple[str, ...], num_envs: int, seed: int,
                 max_episode_steps: int = 0) -> None:
        if num_envs < len(scenarios):
            raise ConfigError(f"num_envs ({num_envs}) must be at least the number of training "
                              f"scenarios ({len(scenarios)})")
        self.scenarios, self.seed, self.max_steps = scenarios, int(seed), max_episode_steps
        self.num_envs = num_envs
        self.group_of = np.arange(num_envs) % len(scenarios)
        self.rows = [np.flatnonzero(self.group_of == g) for g in range(len(scenarios))]
        self.vecs = [TruckACCVecEnv(len(rows), spec.scenario(name),
                                    autoreset_mode=AutoresetMode.DISABLED, **spec.env_kwargs())
                     for name, rows in zip(scenarios, self.rows, strict=True)]
        core0 = self.vecs[0].core
        self.episode = np.zeros(num_envs, dtype=np.int64)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.metrics = [BatchMetrics(len(rows), core0.truck) for rows in self.rows]
        self.local = np.zeros(num_envs, dtype=np.int64)  # a row's index in its scenario's env
        for rows in self.rows:
            self.local[rows] = np.arange(len(rows))
        self.behaviour = np.array(["hmpo"] * num_envs, dtype=object)
        self.obs = np.zeros((num_envs, core0.observe().shape[1]), np.float32)
        self.gear_mask = np.ones((num_envs, 3), dtype=bool)
        self._reset(np.ones(num_envs, dtype=bool))

    @property
    def cores(self) -> list[Any]:
        return [v.core for v in self.vecs]

    def core_of(self, row: int) -> tuple[Any, int]:
        """(the batched core that steps `row`, its index there)."""
        return self.vecs[int(self.group_of[row])].core, int(self.local[row])

    def summary(self, row: int) -> dict[str, Any]:
        """The metrics of `row`'s episode so far."""
        return self.metrics[int(self.group_of[row])].row(int(self.local[row])).summary()

    def _reset(self, rows: np.ndarray) -> None:
        """New episodes for the rows in the mask, each with its own episode seed."""
        for g, vec in enumerate(self.vecs):
            mask = rows[self.rows[g]]
            if not mask.any():
                continue
            seeds = [episode_seed(self.seed, int(r), int(self.episode[r])) for r in self.rows[g]]
            obs, info = vec.reset(seed=seeds, options={"reset_mask": mask})
            sel = self.rows[g][mask]
            self.obs[sel] = obs[mask]
            self.gear_mask[sel] = info["gear_mask"][mask]
        self.steps[rows] = 0
        for g, m in enumerate(self.metrics):
            m.reset(rows[self.rows[g]])

    def step(self, actions: np.ndarray) -> StepBatch:
        """Step every row with `actions` [E, 2]; episodes that ended are logged in `finished`
        and their rows restarted (their next_obs is the episode's last observation)."""
        E = self.num_envs
        obs, mask = self.obs.copy(), self.gear_mask.copy()
        next_obs, next_mask = np.zeros_like(obs), np.ones_like(mask)
        reward, term, trunc = np.zeros(E), np.zeros(E, bool), np.zeros(E, bool)
        applied, intervened = np.asarray(actions[:, 0], dtype=float).copy(), np.zeros(E, bool)
        for g, vec in enumerate(self.vecs):
            rows = self.rows[g]
            o, r, t, tr, info = vec.step(actions[rows])
            next_obs[rows], next_mask[rows] = o, info["gear_mask"]
            reward[rows], term[rows], trunc[rows] = r, t, tr
            safety = info.get("safety")
            if safety:
                applied[rows] = safety["applied_action"]
                intervened[rows] = safety["intervened"]
            self.metrics[g].update(info, r, np.ones(len(rows), dtype=bool))
        self.steps += 1
        if self.max_steps:
            trunc |= ~term & (self.steps >= self.max_steps)
        done = term | trunc
        finished = [Finished(int(r), self.scenarios[self.group_of[r]], self.summary(int(r)),
                             bool(term[r]), str(self.behaviour[r])) for r in np.flatnonzero(done)]
        self.obs, self.gear_mask = next_obs.copy(), next_mask.copy()
        if done.any():
            self.episode[done] += 1
            self._reset(done)
        return StepBatch(obs, mask, next_obs, next_mask, reward, term, trunc, applied,
                         intervened, finished)

    def end_episodes(self, behaviour: str = "hmpo") -> list[Finished]:
        """Cut every episode in progress (logged as not terminated) and start new ones."""
        out = [Finished(r, self.scenarios[self.group_of[r]], self.summary(r), False,
                        str(self.behaviour[r])) for r in range(self.num_envs)]
        self.behaviour[:] = behaviour
        self.episode += 1
        self._reset(np.ones(self.num_envs, dtype=bool))
        return out

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Plain types and arrays (the trainer stores the arrays as tensors)."""
        return {"envs": [_plain_env_state(v.state_dict()) for v in self.vecs],
                "episode": self.episode.copy(), "steps": self.steps.copy(),
                "metrics": [m.state_dict() for m in self.metrics],
                "behaviour": list(self.behaviour)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict`; CheckpointError if it does not fit these envs."""
        try:
            if len(state["envs"]) != len(self.vecs):
                raise ValueError("a different number of training scenarios")
            for vec, st in zip(self.vecs, state["envs"], strict=True):
                vec.load_state_dict(st)
            self.episode[:] = np.asarray(state["episode"], dtype=np.int64)
            self.steps[:] = np.asarray(state["steps"], dtype=np.int64)
            for m, st in zip(self.metrics, state["metrics"], strict=True):
                m.load_state_dict(st)
            self.behaviour[:] = list(state["behaviour"])
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise CheckpointError(f"the envs' state does not fit this run ({exc})") from None
        for g, vec in enumerate(self.vecs):
            self.obs[self.rows[g]] = vec.core.observe()
            self.gear_mask[self.rows[g]] = vec.core.gear_mask()


def _plain_env_state(state: dict[str, Any]) -> dict[str, Any]:
    return {"core": state["core"], "rngs": [_bitgen_state_to_plain(r) for r in state["rngs"]],
            "needs_reset": state["needs_reset"]}
