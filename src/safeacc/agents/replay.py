"""Sequence replay for Retrace: a preallocated ring buffer per environment.

Every row is one env step of one env: obs, the stored torque (the applied or the proposed one,
see `LoopConfig.replay_action`), the gear index, the behaviour policy's log-probability of that
hybrid action, the reward, whether the step terminated (no bootstrap) and whether it ended the
episode for any reason (termination, truncation, or `mark_end`: the end of a warm start's
demonstrations), and the next observation.
Storing `next_obs` per row means a truncated episode still bootstraps from its last state.

Environments step in lockstep, so all rings share one write pointer. A sampled window of T
steps starts anywhere in the buffer; it is valid up to and including the first episode end,
and never runs past the newest row.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from safeacc.errors import CheckpointError, ConfigError

FIELDS = {  # name -> dtype (obs rows have obs_dim entries, masks 3)
    "obs": np.float32, "next_obs": np.float32, "torque": np.float32, "gear": np.int8,
    "logmu": np.float32, "reward": np.float32, "terminated": np.bool_, "end": np.bool_,
    "gear_mask": np.bool_, "next_gear_mask": np.bool_,
}
NUM_GEARS = 3


class SequenceReplay:
    """Bounded replay of `capacity` transitions split over `num_envs` rings."""

    def __init__(self, num_envs: int, capacity: int, obs_dim: int, seq_len: int,
                 seed: int = 0) -> None:
        if num_envs < 1 or seq_len < 1 or capacity < num_envs * (seq_len + 1):
            raise ConfigError(
                f"replay capacity {capacity} too small for {num_envs} envs x {seq_len} steps")
        self.num_envs, self.obs_dim, self.seq_len = num_envs, obs_dim, seq_len
        self.per_env = capacity // num_envs
        self.ptr = 0  # next physical row to write (same for every env)
        self.size = 0  # rows written per env, <= per_env
        self.rng = np.random.default_rng(seed)
        self.data: dict[str, np.ndarray] = {}
        for name, dtype in FIELDS.items():
            extra = (obs_dim,) if "obs" in name else (NUM_GEARS,) if "mask" in name else ()
            self.data[name] = np.zeros((num_envs, self.per_env) + extra, dtype=dtype)

    def __len__(self) -> int:
        """Transitions stored, over all envs."""
        return self.size * self.num_envs

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.data.values())

    def add(self, obs: np.ndarray, torque: np.ndarray, gear: np.ndarray, logmu: np.ndarray,
            reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
            next_obs: np.ndarray, gear_mask: np.ndarray | None = None,
            next_gear_mask: np.ndarray | None = None) -> None:
        """Append one step of every env (arrays with leading dimension num_envs); the gear
        masks of obs and next_obs default to every change allowed."""
        i = self.ptr
        d = self.data
        d["gear_mask"][:, i] = True if gear_mask is None else gear_mask
        d["next_gear_mask"][:, i] = True if next_gear_mask is None else next_gear_mask
        d["obs"][:, i] = obs
        d["next_obs"][:, i] = next_obs
        d["torque"][:, i] = torque
        d["gear"][:, i] = gear
        d["logmu"][:, i] = logmu
        d["reward"][:, i] = reward
        d["terminated"][:, i] = terminated
        d["end"][:, i] = np.logical_or(terminated, truncated)
        self.ptr = (i + 1) % self.per_env
        self.size = min(self.size + 1, self.per_env)

    def mark_end(self, env_index: int) -> None:
        """Cut env `env_index`'s stream after its newest row (its episode will not continue:
        the row still bootstraps from its stored next_obs, like a truncation)."""
        if self.size:
            self.data["end"][env_index, (self.ptr - 1) % self.per_env] = True

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """B windows of T steps: obs [B, T+1, D] and gear_mask [B, T+1, 3] (states 0..T),
        per-step fields [B, T] and `valid` [B, T] (False after the first episode end and past
        the newest row)."""
        if self.size == 0:
            raise ConfigError("cannot sample from an empty replay")
        T, C = self.seq_len, self.per_env
        env = self.rng.integers(0, self.num_envs, size=batch_size)
        start = self.rng.integers(0, self.size, size=batch_size)  # logical, 0 = oldest
        offs = start[:, None] + np.arange(T)[None, :]
        in_buf = offs < self.size
        rows = (self.ptr - self.size + offs) % C
        e = env[:, None]
        d = self.data
        end = d["end"][e, rows] & in_buf
        valid = in_buf & ((np.cumsum(end, axis=1) - end) == 0)
        obs = np.concatenate([d["obs"][env, rows[:, 0]][:, None], d["next_obs"][e, rows]], 1)
        mask = np.concatenate([d["gear_mask"][env, rows[:, 0]][:, None],
                               d["next_gear_mask"][e, rows]], 1)
        return {
            "obs": obs, "gear_mask": mask, "torque": d["torque"][e, rows],
            "gear": d["gear"][e, rows],
            "logmu": d["logmu"][e, rows], "reward": d["reward"][e, rows],
            "terminated": d["terminated"][e, rows] & valid, "valid": valid,
        }

    def rows(self) -> dict[str, np.ndarray]:
        """Every filled row in logical order (oldest first): arrays [num_envs, size, ...]."""
        order = (self.ptr - self.size + np.arange(self.size)) % self.per_env
        return {k: v[:, order] for k, v in self.data.items()}

    def discounted_returns(self, gamma: float, horizon: int = 0
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Return-to-go sum_k gamma^k r_{t+k} of every filled row within its episode
        ([num_envs, size], logical order), and which rows it is trustworthy for: those whose
        episode terminated, or that lie at least `horizon` steps before a truncation or cut
        (nothing after those is known). Monte-Carlo targets for a critic warm start."""
        d = self.rows()
        out = np.zeros(d["reward"].shape, np.float64)
        ok = np.zeros(d["reward"].shape, bool)
        acc = np.zeros(self.num_envs)
        to_end = np.full(self.num_envs, 0)
        exact = np.zeros(self.num_envs, bool)  # the row's episode ended by termination
        for t in range(self.size - 1, -1, -1):
            end = d["end"][:, t] | (t == self.size - 1)
            exact = np.where(end, d["terminated"][:, t], exact)
            to_end = np.where(end, 0, to_end + 1)
            acc = d["reward"][:, t] + gamma * np.where(end, 0.0, acc)
            out[:, t] = acc
            ok[:, t] = exact | (to_end >= horizon)
        return out.astype(np.float32), ok

    def returns_rows(self, gamma: float, horizon: int = 0) -> dict[str, np.ndarray]:
        """The rows `discounted_returns` trusts, flattened: obs, torque, gear and their
        return-to-go ("ret"), for regressing a critic on Monte-Carlo targets."""
        ret, ok = self.discounted_returns(gamma, horizon)
        rows = self.rows()
        return {"obs": rows["obs"][ok], "torque": rows["torque"][ok],
                "gear": rows["gear"][ok].astype(np.int64), "ret": ret[ok]}

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """The filled rows in logical order (oldest first) as tensors, plus the sampler's RNG."""
        return {
            "num_envs": self.num_envs, "per_env": self.per_env, "obs_dim": self.obs_dim,
            "seq_len": self.seq_len, "size": self.size,
            "rng": _bitgen_state_to_plain(self.rng.bit_generator.state),
            "data": {k: torch.from_numpy(np.ascontiguousarray(v))
                     for k, v in self.rows().items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict` into this (identically shaped) buffer."""
        for key in ("num_envs", "per_env", "obs_dim", "seq_len"):
            if int(state[key]) != getattr(self, key):
                raise CheckpointError(
                    f"replay in checkpoint has {key}={state[key]}, config wants "
                    f"{getattr(self, key)}")
        n = int(state["size"])
        for k, v in self.data.items():
            saved = state["data"].get(k)
            if saved is None and "mask" in k:  # a replay from before the gear masks
                v[:, :n] = True
                continue
            if saved is None or tuple(saved.shape) != (v.shape[0], n, *v.shape[2:]):
                raise CheckpointError(f"replay field {k} in checkpoint has the wrong shape")
            v[:, :n] = saved.numpy()
        self.size = n
        self.ptr = n % self.per_env
        self.rng.bit_generator.state = state["rng"]


def _bitgen_state_to_plain(state: Mapping[str, Any]) -> dict[str, Any]:
    """numpy bit-generator state with only plain Python types (for weights_only loading)."""
    out: dict[str, Any] = {}
    for k, v in state.items():
        if isinstance(v, dict):
            out[k] = _bitgen_state_to_plain(v)
        elif isinstance(v, np.ndarray):
            out[k] = v.tolist()
        elif isinstance(v, np.integer):
            out[k] = int(v)
        else:
            out[k] = v
    return out
