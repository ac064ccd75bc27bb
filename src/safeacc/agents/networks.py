"""Actor and critic networks of hybrid MPO (paper section III: 3 hidden layers of 256).

Both use Acme's LayerNormMLP layout: the first layer is Linear -> LayerNorm -> tanh (keeps the
input scale under control), the others Linear -> activation. Gear changes the gearbox would
refuse are masked: a mask [..., 3] of bools (down, hold, up) sets their logits to MASKED, so
their probability is 0 to float precision and every log-probability stays finite.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

NUM_GEARS = 3  # gear change {-1, 0, +1}, index g = change + 1
MASKED = -1e9  # logit of a refused gear change (finite: 0 x MASKED = 0 in KLs and losses)
CRITICS = ("per_gear", "onehot", "dueling", "quadratic")
PEAK_RANGE = 3.0  # |m_g(s)| bound of the quadratic critic's peak (beyond [-1, 1]: a slope)


def _activation(name: str) -> nn.Module:
    return {"elu": nn.ELU(), "relu": nn.ReLU(), "tanh": nn.Tanh()}[name]


def apply_mask(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Logits with the refused gear changes set to MASKED (mask None: all allowed)."""
    if mask is None:
        return logits
    return torch.where(mask, logits, torch.full_like(logits, MASKED))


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
                 init_std: float = 0.2, min_std: float = 1e-3,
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
        self.std_scale = init_std / math.log(2.0)
        self.min_std = min_std
        self.min_gear_prob = min_gear_prob
        # while True the gear head is bypassed: uniform over the three gear changes (the
        # learner sets it during `gear_uniform_updates`; not a parameter, not saved)
        self.gear_uniform = False

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs [..., D] (and the gear mask [..., 3]) -> torque mean [...], torque std [...],
        gear logits [..., 3] (refused changes at MASKED)."""
        h = self.torso(obs)
        mean = torch.tanh(self.mean_head(h)).squeeze(-1)
        std = F.softplus(self.std_head(h)).squeeze(-1) * self.std_scale + self.min_std
        logits = self.gear_head(h)
        if self.gear_uniform:
            logits = torch.zeros_like(logits)
        elif self.min_gear_prob > 0.0:
            p = self.min_gear_prob + (1.0 - NUM_GEARS * self.min_gear_prob) * logits.softmax(-1)
            logits = p.log()
        return mean, std, apply_mask(logits, mask)


class Critic(nn.Module):
    """Q(s, torque) for every gear change at once (`critic="per_gear"`: one output per gear
    change, one pass values all three), the same split as V + A (`"dueling"`: Q_g = V(s, u) +
    A_g - mean_g A, so a change of the value level moves all three gears together and the
    gear differences are their own output), Q(s, torque, onehot(gear)) (`"onehot"`: the
    paper's layout, one pass per gear) or NAF's quadratic (`"quadratic"`: Q_g = V_g(s) -
    P_g(s) (u - m_g(s))^2 / 2, the curvature P >= 0, and V, P and the peak m all from the
    state alone, so each state has its own torque slope and a flat truth is P = 0). The
    torque is clipped to [-1, 1] on the way in: the env applies clip(u), so Q of an unbounded
    Gaussian sample is Q of what is proposed. `out` is the value output (its bias is where
    `critic_init` puts the returns' scale)."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str = "elu",
                 kind: str = "per_gear") -> None:
        super().__init__()
        if kind not in CRITICS:
            raise ValueError(f"critic must be one of {CRITICS}, got '{kind}'")
        self.obs_dim, self.kind = obs_dim, kind
        n_in = obs_dim + {"onehot": 1 + NUM_GEARS, "quadratic": 0}.get(kind, 1)
        self.body = LayerNormMLP(n_in, hidden, activation)
        self.out = nn.Linear(hidden[-1], 1 if kind in ("onehot", "dueling") else NUM_GEARS)
        if kind == "dueling":  # the gear advantages, centred in all_gears
            self.adv = nn.Linear(hidden[-1], NUM_GEARS)
        if kind == "quadratic":  # the peak m_g(s) and curvature P_g(s) of the torque
            self.peak = nn.Linear(hidden[-1], NUM_GEARS)
            self.curvature = nn.Linear(hidden[-1], NUM_GEARS)

    def _quadratic(self, h: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Q [..., 3] of the quadratic layout from the state features h [..., H] and the
        clipped torque u [..., 1]."""
        peak = PEAK_RANGE * torch.tanh(self.peak(h))
        return self.out(h) - 0.5 * F.softplus(self.curvature(h)) * (u - peak) ** 2

    def all_gears(self, obs: torch.Tensor, torque: torch.Tensor) -> torch.Tensor:
        """obs [..., D], torque [...] -> Q [..., 3], one value per gear change."""
        u = torque.clamp(-1.0, 1.0).unsqueeze(-1)
        if self.kind == "quadratic":
            return self._quadratic(self.body(obs), u)
        if self.kind != "onehot":
            h = self.body(torch.cat([obs, u], dim=-1))
            if self.kind == "per_gear":
                return self.out(h)
            a = self.adv(h)
            return self.out(h) + a - a.mean(-1, keepdim=True)
        shape = torque.shape
        o = obs.unsqueeze(-2).expand(*shape, NUM_GEARS, obs.shape[-1])
        uu = u.unsqueeze(-2).expand(*shape, NUM_GEARS, 1)
        g = torch.eye(NUM_GEARS, dtype=obs.dtype).expand(*shape, NUM_GEARS, NUM_GEARS)
        return self.out(self.body(torch.cat([o, uu, g], dim=-1))).squeeze(-1)

    def forward(self, obs: torch.Tensor, torque: torch.Tensor, gear: torch.Tensor
                ) -> torch.Tensor:
        """obs [..., D], torque [...], gear index [...] (long) -> Q [...]."""
        if self.kind == "onehot":  # one pass at the given gear only
            x = torch.cat([obs, torque.clamp(-1.0, 1.0).unsqueeze(-1),
                           F.one_hot(gear, NUM_GEARS).to(obs.dtype)], dim=-1)
            return self.out(self.body(x)).squeeze(-1)
        return self.all_gears(obs, torque).gather(-1, gear.unsqueeze(-1)).squeeze(-1)

    def enumerate_gears(self, obs: torch.Tensor, torques: torch.Tensor) -> torch.Tensor:
        """Q for N torque samples at every state, each with all three gears:
        obs [S, D], torques [N, S] -> Q [N, 3, S]."""
        N, S = torques.shape
        if self.kind == "quadratic":  # the state features once, broadcast over the samples
            u = torques.clamp(-1.0, 1.0).unsqueeze(-1)  # [N, S, 1]
            return self._quadratic(self.body(obs), u).permute(0, 2, 1)
        q = self.all_gears(obs.unsqueeze(0).expand(N, S, obs.shape[-1]), torques)  # [N, S, 3]
        return q.permute(0, 2, 1)

    def each(self, obs: torch.Tensor, torque: torch.Tensor, gear: torch.Tensor
             ) -> list[torch.Tensor]:
        """Every member's Q at (s, u, g): the values the critic loss regresses."""
        return [self(obs, torque, gear)]

    @torch.no_grad()
    def shift_(self, value: float) -> None:
        """Add `value` to every output (the initial value of the returns' scale)."""
        self.out.bias.add_(value)


class TwinCritic(nn.Module):
    """Two critics of one layout, valued by their minimum (clipped double Q, Fujimoto et al.
    2018): an actor that climbs one critic's error is held back by the other's."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str = "elu",
                 kind: str = "per_gear") -> None:
        super().__init__()
        self.obs_dim, self.kind = obs_dim, kind
        self.first = Critic(obs_dim, hidden, activation, kind)
        self.second = Critic(obs_dim, hidden, activation, kind)

    @property
    def members(self) -> tuple[Critic, Critic]:
        return self.first, self.second

    def all_gears(self, obs: torch.Tensor, torque: torch.Tensor) -> torch.Tensor:
        """obs [..., D], torque [...] -> min over members of Q [..., 3]."""
        a, b = (m.all_gears(obs, torque) for m in self.members)
        return torch.minimum(a, b)

    def forward(self, obs: torch.Tensor, torque: torch.Tensor, gear: torch.Tensor
                ) -> torch.Tensor:
        """obs [..., D], torque [...], gear index [...] (long) -> min over members of Q."""
        a, b = self.each(obs, torque, gear)
        return torch.minimum(a, b)

    def enumerate_gears(self, obs: torch.Tensor, torques: torch.Tensor) -> torch.Tensor:
        """obs [S, D], torques [N, S] -> min over members of Q [N, 3, S]."""
        a, b = (m.enumerate_gears(obs, torques) for m in self.members)
        return torch.minimum(a, b)

    def each(self, obs: torch.Tensor, torque: torch.Tensor, gear: torch.Tensor
             ) -> list[torch.Tensor]:
        """Both members' Q at (s, u, g): each is regressed on the same targets."""
        return [m(obs, torque, gear) for m in self.members]

    def shift_(self, value: float) -> None:
        """Add `value` to both members' outputs."""
        for m in self.members:
            m.shift_(value)
