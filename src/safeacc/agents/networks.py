"""Actor and critic networks of hybrid MPO (paper section III: 3 hidden layers of 256).

Both use Acme's LayerNormMLP layout: the first layer is Linear -> LayerNorm -> tanh (keeps the
input scale under control), the others Linear -> activation.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

NUM_GEARS = 3  # gear change {-1, 0, +1}, index g = change + 1


def _activation(name: str) -> nn.Module:
    return {"elu": nn.ELU(), "relu": nn.ReLU(), "tanh": nn.Tanh()}[name]


class LayerNormMLP(nn.Sequential):
    """Linear-LayerNorm-tanh, then (Linear-activation) for the remaining hidden sizes."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], activation: str = "elu") -> None:
        layers: list[nn.Module] = [nn.Linear(in_dim, hidden[0]), nn.LayerNorm(hidden[0]),
                                   nn.Tanh()]
        for a, b in zip(hidden[:-1], hidden[1:], strict=True):
            layers += [nn.Linear(a, b), _activation(activation)]
        super().__init__(*layers)


class Actor(nn.Module):
    """Shared torso; a Gaussian head for the normalised torque (tanh mean, softplus std) and a
    softmax head over the three gear changes.

    `min_gear_prob` is the categorical's analogue of `min_std`: every gear change keeps at
    least this probability, pi = p_min + (1 - 3 p_min) softmax(raw), and the head returns
    log pi as its logits (0 = the plain softmax, bit for bit)."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str = "elu",
                 init_std: float = 0.5, min_std: float = 1e-3,
                 min_gear_prob: float = 0.0) -> None:
        super().__init__()
        self.torso = LayerNormMLP(obs_dim, hidden, activation)
        self.mean_head = nn.Linear(hidden[-1], 1)
        self.std_head = nn.Linear(hidden[-1], 1)
        self.gear_head = nn.Linear(hidden[-1], NUM_GEARS)
        for head in (self.mean_head, self.std_head, self.gear_head):  # start near uniform
            nn.init.uniform_(head.weight, -1e-3, 1e-3)
            nn.init.zeros_(head.bias)
        # std = softplus(x) * init_std / softplus(0) + min_std, so std = init_std + min_std at 0
        self.std_scale = (init_std) / math.log(2.0)
        self.min_std = min_std
        self.min_gear_prob = min_gear_prob
        # while True the gear head is bypassed: uniform over the three gear changes (the
        # learner sets it during `gear_uniform_updates`; not a parameter, not saved)
        self.gear_uniform = False

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs [..., D] -> torque mean [...], torque std [...], gear logits [..., 3]."""
        h = self.torso(obs)
        mean = torch.tanh(self.mean_head(h)).squeeze(-1)
        std = F.softplus(self.std_head(h)).squeeze(-1) * self.std_scale + self.min_std
        logits = self.gear_head(h)
        if self.gear_uniform:
            return mean, std, torch.zeros_like(logits)
        if self.min_gear_prob > 0.0:
            p = self.min_gear_prob + (1.0 - NUM_GEARS * self.min_gear_prob) * logits.softmax(-1)
            logits = p.log()
        return mean, std, logits


class Critic(nn.Module):
    """Q(s, torque, onehot(gear)). The torque is clipped to [-1, 1] on the way in: the env
    applies clip(u), so Q of an unbounded Gaussian sample is Q of what actually happens."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str = "elu") -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.body = LayerNormMLP(obs_dim + 1 + NUM_GEARS, hidden, activation)
        self.out = nn.Linear(hidden[-1], 1)

    def forward(self, obs: torch.Tensor, torque: torch.Tensor, gear: torch.Tensor
                ) -> torch.Tensor:
        """obs [..., D], torque [...], gear index [...] (long) -> Q [...]."""
        x = torch.cat([obs, torque.clamp(-1.0, 1.0).unsqueeze(-1),
                       F.one_hot(gear, NUM_GEARS).to(obs.dtype)], dim=-1)
        return self.out(self.body(x)).squeeze(-1)

    def enumerate_gears(self, obs: torch.Tensor, torques: torch.Tensor) -> torch.Tensor:
        """Q for N torque samples at every state, each with all three gears.

        obs [S, D], torques [N, S] -> Q [N, 3, S], as one flat batch of N*3*S rows. (Splitting
        the first layer into a per-state and a per-action part was measured: the broadcast
        sums over [N, 3, S, H] cost more than the small first-layer matmul they save.)"""
        N, S = torques.shape
        o = obs.unsqueeze(0).unsqueeze(0).expand(N, NUM_GEARS, S, obs.shape[-1])
        u = torques.unsqueeze(1).expand(N, NUM_GEARS, S)
        g = torch.arange(NUM_GEARS, device=obs.device).view(1, NUM_GEARS, 1).expand(N, -1, S)
        q = self(o.reshape(-1, obs.shape[-1]), u.reshape(-1), g.reshape(-1))
        return q.reshape(N, NUM_GEARS, S)
