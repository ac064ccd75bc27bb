"""The trained HMPO policy as a deterministic controller: mean torque, most likely gear change."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.networks import Actor
from safeacc.errors import CheckpointError, ConfigError


class HMPOController:
    """Deterministic HMPO policy as a `safeacc.controllers.Controller`: mean torque, most
    likely gear change."""

    def __init__(self, actor: Actor, use_gear_mask: bool = True) -> None:
        self.actor = actor.eval()
        self.use_gear_mask = use_gear_mask  # False for policies trained without masks

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Stateless policy: nothing to reset."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        mask = info.get("gear_mask") if info else None
        return self.act_batch(np.asarray(obs, np.float32)[None],
                              {"gear_mask": np.asarray(mask)[None]} if mask is not None
                              else None)[0]

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """Actions [n, 2] for observations [n, obs_dim] in one forward pass; info["gear_mask"]
        [n, 3], if given, keeps the refused gear changes out of the argmax."""
        mask = info.get("gear_mask") if info and self.use_gear_mask else None
        m = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=bool))
        mean, _, logits = self.actor(torch.as_tensor(np.asarray(obs, np.float32)), m)
        return torch.stack([mean.clamp(-1.0, 1.0), logits.argmax(-1).float() - 1.0],
                           dim=-1).numpy().astype(np.float32)


def load_controller(path: str | Path, obs_dim: int | None = None) -> HMPOController:
    """Load a training checkpoint's online actor as a deterministic controller; `obs_dim` is
    the observation size of the env it will drive (checked when given). Every way the file can
    fail to hold such an actor is one CheckpointError line naming the file."""
    data = load_checkpoint(path)
    learner = data["learner"]
    n = learner["obs_dim"]  # an integer >= 1: load_checkpoint checked it
    if obs_dim is not None and n != obs_dim:
        raise CheckpointError(f"{path}: the policy takes {n} observations, the env gives "
                              f"{obs_dim}")
    try:
        saved = agent_config_dict(data)
        config = HMPOConfig.from_dict(saved, strict=False)
    except (ConfigError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: checkpoint's agent config is unusable ({exc})"
                              ) from None
    try:
        actor = Actor(n, config.hidden_sizes, config.activation, config.init_std,
                      config.min_std, config.min_gear_prob)
        actor.load_state_dict(learner["actor"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        text = " ".join(str(exc).split()).replace("Error(s) in loading state_dict for Actor: ",
                                                  "")
        raise CheckpointError(f"{path}: checkpoint's actor does not fit an HMPO actor of "
                              f"{n} inputs and hidden sizes {config.hidden_sizes} "
                              f"({(text or type(exc).__name__)[:200]})") from None
    if not all(bool(torch.isfinite(t).all()) for t in actor.state_dict().values()):
        raise CheckpointError(f"{path}: checkpoint's actor has non-finite weights")
    controller = HMPOController(actor, use_gear_mask=bool(saved.get("gear_mask", False)))
    probe = controller.act_batch(np.zeros((1, n), np.float32))
    if probe.shape != (1, 2) or not np.all(np.isfinite(probe)):
        raise CheckpointError(f"{path}: checkpoint's actor gives no usable action")
    return controller


def agent_config_dict(data: dict[str, Any]) -> dict[str, Any]:
    """The agent's settings in a checkpoint: its "agent" block, or (older files) the flat
    "config" that also held the loop's."""
    cfg = data.get("agent", data.get("config"))
    if not isinstance(cfg, dict):
        raise CheckpointError("checkpoint lacks its agent config (a dict)")
    return dict(cfg)
