"""Hybrid MPO (paper section III, Table 1): config, learner, checkpoints, evaluation policy.

Reading order: `HMPOConfig` (every hyperparameter, paper values as defaults), `Duals` (the
Lagrange multipliers, softplus-parameterised), `HMPOLearner.act` (behaviour policy),
`HMPOLearner.update` (Retrace critic step, E-step, M-step), checkpoint I/O, `load_controller`.

The hybrid action is (u, g): u ~ N(mean, std) an unbounded normalised torque (the env gets
clip(u, -1, 1)) and g ~ Cat over the gear changes {-1, 0, +1} (env action[1] = g - 1).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import random
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from safeacc.agents import losses as L
from safeacc.agents.networks import NUM_GEARS, Actor, Critic
from safeacc.errors import CheckpointError, ConfigError

CHECKPOINT_FORMAT = "safeacc-hmpo"
CHECKPOINT_VERSION = 1


def _inv_softplus(y: float) -> float:
    return float(y + math.log(-math.expm1(-y)))  # log(exp(y) - 1), stable for large y


@dataclass
class HMPOConfig:
    """Every hyperparameter of the agent and its training loop (saved with each run)."""

    # --- networks (paper: 3 hidden layers of 256 for actor torso and critic)
    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    activation: str = "elu"
    init_std: float = 0.5  # initial torque std (normalised units)
    min_std: float = 1e-3
    # floor on each gear change's probability (min_std's analogue; 0 = plain softmax): keeps
    # shifts sampled after the gear head collapses to "hold" (docs/agent.md, session 3)
    min_gear_prob: float = 0.0
    # prior over the enumerated gears in the E-step: "policy" = pi_old(g) (MPO as written; a
    # collapsed gear head then stays collapsed), "uniform" = 1/3 each, so the E-step's gear
    # weights follow Q alone and the KL bound eps_gear sets how fast the head may follow
    gear_prior: str = "policy"
    # learner updates during which every gear change has probability 1/3 (behaviour, target
    # and E-step prior; the gear head untrained), so the critic and the torque head see every
    # gear at every speed before the head may commit (not in the paper; docs/agent.md session 5)
    gear_uniform_updates: int = 0
    # --- MPO (Table 1)
    gamma: float = 0.99
    num_samples: int = 20  # torque samples per state in the E-step (gears are enumerated)
    epsilon: float = 0.1  # temperature dual bound, KL(q || pi_old)
    epsilon_mean: float = 0.1
    epsilon_std: float = 0.001
    epsilon_gear: float = 0.1
    init_temperature: float = 1.0
    init_alpha_mean: float = 10.0  # Table 1: alpha_c = 10
    init_alpha_std: float = 10.0  # alpha_c again (continuous head)
    init_alpha_gear: float = 10.0  # Table 1: alpha_d = 10
    actor_lr: float = 1e-4
    critic_lr: float = 1e-5
    dual_lr: float = 1e-2
    grad_clip: float = 40.0
    target_update_period: int = 100  # learner steps between hard copies to the targets
    policy_warmup_updates: int = 0  # learner steps that train only the critic (not in paper)
    # --- Retrace critic
    retrace_steps: int = 15
    retrace_lambda: float = 1.0
    batch_size: int = 16  # sequences per update: 16 x 15 = 240 transitions, 16 x 16 states
    reward_scale: float = 1.0
    # --- replay
    replay_capacity: int = 1_000_000  # transitions, over all envs
    replay_action: str = "applied"  # "applied" (safety filter output) | "proposed"
    min_replay: int = 2_000  # transitions before the first update
    # --- training loop
    num_envs: int = 4
    steps_per_iteration: int = 16  # env steps of each env between learner phases
    updates_per_iteration: int = 4  # learner updates per phase (replay ratio ~ 15)
    max_episode_steps: int = 0  # 0 = run the drive cycle to its end
    torch_threads: int = 2
    log_every: int = 50  # learner updates between TensorBoard scalars
    keep_checkpoints: int = 2
    # --- demonstration warm start (not in the paper; off by default, docs/agent.md)
    demo_steps: int = 0  # env steps per env driven by the PID baseline before learning
    bc_updates: int = 0  # supervised actor updates on those demonstrations
    bc_batch_size: int = 64  # sequences per behaviour-cloning update
    bc_lr: float = 1e-3
    bc_std: float = 0.05  # torque std the cloned policy starts exploring with
    bc_gear_smoothing: float = 0.05  # label smoothing of the cloned gear head (exploration)
    critic_pretrain_updates: int = 0  # critic regressions on the demonstrations' returns

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError on a value outside its valid range."""
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ConfigError(msg)
        need(len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
             f"hidden_sizes must be positive, got {self.hidden_sizes}")
        need(self.activation in ("elu", "relu", "tanh"),
             f"activation must be elu, relu or tanh, got '{self.activation}'")
        need(0.0 < self.gamma <= 1.0, f"gamma must be in (0, 1], got {self.gamma}")
        need(0.0 <= self.retrace_lambda <= 1.0,
             f"retrace_lambda must be in [0, 1], got {self.retrace_lambda}")
        for name in ("epsilon", "epsilon_mean", "epsilon_std", "epsilon_gear", "init_std",
                     "min_std", "init_temperature", "init_alpha_mean", "init_alpha_std",
                     "init_alpha_gear", "actor_lr", "critic_lr", "dual_lr", "grad_clip",
                     "reward_scale", "bc_lr", "bc_std"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0,
                 f"{name} must be a finite number > 0, got {v}")
        for name in ("num_samples", "target_update_period", "retrace_steps", "batch_size",
                     "replay_capacity", "num_envs", "steps_per_iteration", "torch_threads",
                     "log_every", "keep_checkpoints", "bc_batch_size"):
            v = getattr(self, name)
            need(isinstance(v, int) and v >= 1, f"{name} must be an integer >= 1, got {v}")
        for name in ("min_replay", "updates_per_iteration", "max_episode_steps",
                     "policy_warmup_updates", "demo_steps", "bc_updates",
                     "critic_pretrain_updates", "gear_uniform_updates"):
            v = getattr(self, name)
            need(isinstance(v, int) and v >= 0, f"{name} must be an integer >= 0, got {v}")
        need(isinstance(self.min_gear_prob, (int, float)) and 0.0 <= self.min_gear_prob < 1 / 3,
             f"min_gear_prob must be in [0, 1/3), got {self.min_gear_prob}")
        need(self.gear_prior in ("policy", "uniform"),
             f"gear_prior must be 'policy' or 'uniform', got '{self.gear_prior}'")
        need(0.0 <= self.bc_gear_smoothing < 1.0,
             f"bc_gear_smoothing must be in [0, 1), got {self.bc_gear_smoothing}")
        need(self.replay_action in ("applied", "proposed"),
             f"replay_action must be 'applied' or 'proposed', got '{self.replay_action}'")
        need(self.replay_capacity >= self.num_envs * (self.retrace_steps + 1),
             "replay_capacity must hold at least one sequence per env")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HMPOConfig:
        """Build from a (possibly partial) dict; unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown HMPO config key(s): {', '.join(unknown)}")
        return cls(**d)

    def learning_dict(self) -> dict[str, Any]:
        """to_dict() without the RUNTIME_KEYS: what must match for a checkpoint to resume."""
        return {k: v for k, v in self.to_dict().items() if k not in RUNTIME_KEYS}

    def replace(self, **changes: Any) -> HMPOConfig:
        return HMPOConfig.from_dict({**self.to_dict(), **changes})


# config keys that change how a run executes, not what it learns: `--set` may change them
# when resuming (e.g. fewer torch threads on a busier machine)
RUNTIME_KEYS = frozenset({"torch_threads", "log_every", "keep_checkpoints"})


def parse_override(text: str) -> tuple[str, Any]:
    """'key=value' -> (key, value typed like the config field); for `--set` on the CLI."""
    key, sep, raw = text.partition("=")
    key = key.strip().replace("-", "_")
    fields = {f.name: f for f in dataclasses.fields(HMPOConfig)}
    if not sep or key not in fields:
        raise ConfigError(f"--set expects key=value with key one of the HMPO config fields, "
                          f"got '{text}'")
    default = getattr(HMPOConfig(), key)
    try:
        if isinstance(default, tuple):
            return key, tuple(int(x) for x in raw.split(",") if x.strip())
        if isinstance(default, bool):
            return key, raw.strip().lower() in ("1", "true", "yes")
        if isinstance(default, int):
            return key, int(raw)
        if isinstance(default, float):
            return key, float(raw)
    except ValueError:
        raise ConfigError(f"--set {key}: cannot read '{raw}' as {type(default).__name__}"
                          ) from None
    return key, raw.strip()


class Duals(torch.nn.Module):
    """Temperature eta and the KL multipliers alpha_mean, alpha_std, alpha_gear.

    Each is softplus(raw) + 1e-8: positive whatever the optimiser does to `raw`."""

    NAMES = ("temperature", "alpha_mean", "alpha_std", "alpha_gear")

    def __init__(self, config: HMPOConfig) -> None:
        super().__init__()
        init = (config.init_temperature, config.init_alpha_mean, config.init_alpha_std,
                config.init_alpha_gear)
        for name, value in zip(self.NAMES, init, strict=True):
            self.register_parameter(name, torch.nn.Parameter(
                torch.tensor(_inv_softplus(value), dtype=torch.float32)))

    def value(self, name: str) -> torch.Tensor:
        return F.softplus(getattr(self, name)) + 1e-8


@dataclass
class ActOutput:
    """What the behaviour policy did for a batch of envs (numpy, leading dim = envs)."""

    torque: np.ndarray  # unbounded sample u (the env gets clip(u, -1, 1))
    gear: np.ndarray  # index 0..2 (change -1, 0, +1)
    mean: np.ndarray
    std: np.ndarray
    logits: np.ndarray

    def env_action(self) -> np.ndarray:
        """[E, 2] Box action: clipped torque, gear index mapped to -1, 0, +1."""
        return np.stack([np.clip(self.torque, -1.0, 1.0),
                         self.gear.astype(np.float32) - 1.0], axis=-1).astype(np.float32)

    def log_prob(self, torque: np.ndarray) -> np.ndarray:
        """log mu(torque, gear) = log N(torque; mean, std) + log Cat(gear), per env."""
        z = (torque - self.mean) / self.std
        lp_u = -0.5 * z * z - np.log(self.std) - 0.5 * L.LOG_2PI
        logits = self.logits - self.logits.max(-1, keepdims=True)
        lp_g = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
        return (lp_u + np.take_along_axis(lp_g, self.gear[:, None].astype(np.int64), 1)[:, 0]
                ).astype(np.float32)


class HMPOLearner:
    """Networks, target networks, duals, optimisers and one `update` per sampled batch."""

    def __init__(self, obs_dim: int, config: HMPOConfig, seed: int = 0) -> None:
        self.config, self.obs_dim = config, obs_dim
        c = config
        torch.manual_seed(seed)
        self.actor = Actor(obs_dim, c.hidden_sizes, c.activation, c.init_std, c.min_std,
                           c.min_gear_prob)
        self.critic = Critic(obs_dim, c.hidden_sizes, c.activation)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.duals = Duals(c)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr)
        self.dual_opt = torch.optim.Adam(self.duals.parameters(), lr=c.dual_lr)
        self.act_gen = torch.Generator().manual_seed(seed * 2 + 1)
        self.learn_gen = torch.Generator().manual_seed(seed * 2 + 2)
        self.steps = 0

    # ------------------------------------------------------------------ acting
    def _set_gear_mode(self) -> None:
        """Uniform gear changes for the first `gear_uniform_updates` learner steps."""
        uniform = self.steps < self.config.gear_uniform_updates
        self.actor.gear_uniform = self.target_actor.gear_uniform = uniform

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> ActOutput:
        """Sample the behaviour policy (online actor) for a batch of observations [E, D]."""
        self._set_gear_mode()
        mean, std, logits = self.actor(torch.as_tensor(obs, dtype=torch.float32))
        u = mean + std * torch.randn(mean.shape, generator=self.act_gen)
        gear = torch.multinomial(torch.softmax(logits, -1), 1, generator=self.act_gen)[:, 0]
        return ActOutput(u.numpy(), gear.numpy().astype(np.int8), mean.numpy(), std.numpy(),
                         logits.numpy())

    # ------------------------------------------------------------------ learning
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """One learner step on B replayed sequences; returns detached diagnostics."""
        c = self.config
        self._set_gear_mode()
        obs = torch.as_tensor(batch["obs"])  # [B, T+1, D]
        B, T1, D = obs.shape
        T = T1 - 1
        torque = torch.as_tensor(batch["torque"])  # [B, T]
        gear = torch.as_tensor(batch["gear"]).long()
        logmu = torch.as_tensor(batch["logmu"])
        reward = torch.as_tensor(batch["reward"]) * c.reward_scale
        valid = torch.as_tensor(batch["valid"])
        terminated = torch.as_tensor(batch["terminated"])
        discount = c.gamma * (~terminated).float()
        # states used for policy improvement: window start, then every valid non-terminal s'
        state_mask = torch.cat([torch.ones(B, 1, dtype=torch.bool), valid & ~terminated], 1)
        states = obs.reshape(B * T1, D)
        mask = state_mask.reshape(-1)
        N, S = c.num_samples, B * T1

        # ---- target policy samples and their Q (shared by Retrace and the E-step)
        with torch.no_grad():
            t_mean, t_std, t_logits = self.target_actor(states)  # [S]
            t_logp_gear = torch.log_softmax(t_logits, -1)  # [S, 3]
            u = t_mean + t_std * torch.randn((N, S), generator=self.learn_gen)  # [N, S]
            q_samples = self.target_critic.enumerate_gears(states, u)  # [N, 3, S]
            v = (q_samples.mean(0) * t_logp_gear.exp().T).sum(0).reshape(B, T1)
            step_states = obs[:, :T]
            q_taken_target = self.target_critic(step_states, torque, gear)  # [B, T]
            lp_u = L.normal_log_prob(torque, t_mean.reshape(B, T1)[:, :T],
                                     t_std.reshape(B, T1)[:, :T])
            lp_g = t_logp_gear.reshape(B, T1, NUM_GEARS)[:, :T].gather(
                -1, gear.unsqueeze(-1)).squeeze(-1)
            targets = L.retrace_targets(reward, discount, q_taken_target, v[:, 1:],
                                        lp_u + lp_g - logmu, valid, c.retrace_lambda)

        # ---- critic: regress Q(s_t, a_t) on the Retrace targets
        q = self.critic(step_states, torque, gear)
        critic_loss = 0.5 * L.masked_mean((q - targets) ** 2, valid)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), c.grad_clip)
        self.critic_opt.step()

        # ---- E-step: weights over N torque samples x 3 gears, temperature dual
        eta = self.duals.value("temperature")
        q_flat = q_samples.reshape(N * NUM_GEARS, S)
        gear_prior = (t_logp_gear if c.gear_prior == "policy"
                      else torch.full_like(t_logp_gear, -math.log(NUM_GEARS)))
        log_prior = L.hybrid_log_prior(gear_prior, N)
        weights = L.e_step_weights(q_flat, log_prior, eta)
        loss_eta = L.temperature_dual(q_flat, log_prior, eta, c.epsilon, mask)

        # ---- M-step: weighted maximum likelihood under decoupled KL bounds
        mean, std, logits = self.actor(states)
        m = L.m_step_losses(weights.reshape(N, NUM_GEARS, S), u, t_mean, t_std, t_logp_gear,
                            mean, std, torch.log_softmax(logits, -1), mask)
        pen_mean, dual_mean = L.kl_penalty_and_dual_loss(
            m["kl_mean"], self.duals.value("alpha_mean"), c.epsilon_mean)
        pen_std, dual_std = L.kl_penalty_and_dual_loss(
            m["kl_std"], self.duals.value("alpha_std"), c.epsilon_std)
        pen_gear, dual_gear = L.kl_penalty_and_dual_loss(
            m["kl_gear"], self.duals.value("alpha_gear"), c.epsilon_gear)
        policy_loss = (m["loss_mean"] + m["loss_std"] + m["loss_gear"]
                       + pen_mean + pen_std + pen_gear)
        dual_loss = loss_eta + dual_mean + dual_std
        if not self.actor.gear_uniform:  # a bypassed head has KL 0: its multiplier would
            dual_loss = dual_loss + dual_gear  # only decay, and release it unconstrained
        if self.steps >= c.policy_warmup_updates:  # the critic alone learns first
            self.actor_opt.zero_grad(set_to_none=True)
            self.dual_opt.zero_grad(set_to_none=True)
            (policy_loss + dual_loss).backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), c.grad_clip)
            self.actor_opt.step()
            self.dual_opt.step()

        # ---- targets: periodic hard copy
        self.steps += 1
        if self.steps % c.target_update_period == 0:
            self.sync_targets()

        with torch.no_grad():
            kl_q = L.masked_mean(L.nonparametric_kl(weights, log_prior), mask)
            return {
                "loss/critic": critic_loss.detach(), "loss/policy": policy_loss.detach(),
                "loss/temperature": loss_eta.detach(), "dual/eta": eta.detach(),
                "dual/alpha_mean": self.duals.value("alpha_mean").detach(),
                "dual/alpha_std": self.duals.value("alpha_std").detach(),
                "dual/alpha_gear": self.duals.value("alpha_gear").detach(),
                "kl/q_pi": kl_q, "kl/mean": m["kl_mean"].detach(),
                "kl/std": m["kl_std"].detach(), "kl/gear": m["kl_gear"].detach(),
                "q/replayed": L.masked_mean(q.detach(), valid),
                "q/retrace_target": L.masked_mean(targets, valid),
                "q/sampled_mean": q_samples.mean(), "policy/std": L.masked_mean(std, mask),
                "policy/gear_entropy": L.masked_mean(
                    -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1), mask),
                "retrace/c_mean": L.masked_mean(torch.exp(torch.clamp(
                    lp_u + lp_g - logmu, max=0.0)), valid),
            }

    # ------------------------------------------------------------------ warm start
    def clone_step(self, batch: dict[str, np.ndarray],
                   optimiser: torch.optim.Optimizer) -> dict[str, float]:
        """One behaviour-cloning step on replayed demonstrations: torque mean by least squares
        (scaled as a Gaussian likelihood with std `bc_std`), std pulled to `bc_std`, gear head
        by label-smoothed cross-entropy. The target actor follows at the end of cloning."""
        c = self.config
        T = batch["torque"].shape[1]
        obs = torch.as_tensor(batch["obs"][:, :T])
        valid = torch.as_tensor(batch["valid"])
        target = torch.as_tensor(batch["torque"]).clamp(-1.0, 1.0)
        gear = torch.as_tensor(batch["gear"]).long()
        mean, std, logits = self.actor(obs)
        logp = torch.log_softmax(logits, -1)
        s = c.bc_gear_smoothing
        ce = -((1.0 - s) * logp.gather(-1, gear.unsqueeze(-1)).squeeze(-1) + s * logp.mean(-1))
        loss_mean = L.masked_mean((mean - target) ** 2, valid) / (2.0 * c.bc_std ** 2)
        loss_std = L.masked_mean((std / c.bc_std - 1.0) ** 2, valid)
        loss_gear = L.masked_mean(ce, valid)
        loss = loss_mean + loss_std + loss_gear
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), c.grad_clip)
        optimiser.step()
        with torch.no_grad():
            rmse = torch.sqrt(L.masked_mean((mean - target) ** 2, valid))
            acc = L.masked_mean((logits.argmax(-1) == gear).float(), valid)
        return {"bc/loss": loss.item(), "bc/torque_rmse": float(rmse),
                "bc/gear_accuracy": float(acc)}

    def demo_log_prob(self) -> float:
        """Behaviour log-probability given to a demonstration step: the PID modelled as its
        action plus N(0, bc_std) torque noise and the cloned gear head's label smoothing, so
        Retrace's truncated weights pi/mu stay near 1 where the clone agrees with it."""
        c = self.config
        s = c.bc_gear_smoothing
        return float(-math.log(c.bc_std) - 0.5 * L.LOG_2PI + math.log(1.0 - s + s / NUM_GEARS))

    def fit_critic_step(self, obs: np.ndarray, torque: np.ndarray, gear: np.ndarray,
                        target: np.ndarray, optimiser: torch.optim.Optimizer) -> float:
        """One regression step of Q(s, a) on given targets (Monte-Carlo warm start)."""
        q = self.critic(torch.as_tensor(obs), torch.as_tensor(torque),
                        torch.as_tensor(gear).long())
        loss = 0.5 * ((q - torch.as_tensor(target)) ** 2).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.config.grad_clip)
        optimiser.step()
        return loss.item()

    def sync_targets(self) -> None:
        """Hard copy of the online networks into the targets (periodic, and after a warm
        start)."""
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue learning exactly (tensors and plain types only)."""
        return {
            "obs_dim": self.obs_dim, "steps": self.steps,
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "target_actor": self.target_actor.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "duals": self.duals.state_dict(), "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(), "dual_opt": self.dual_opt.state_dict(),
            "act_gen": self.act_gen.get_state(), "learn_gen": self.learn_gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps = int(state["steps"])
        for name in ("actor", "critic", "target_actor", "target_critic", "duals", "actor_opt",
                     "critic_opt", "dual_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.act_gen.set_state(state["act_gen"])
        self.learn_gen.set_state(state["learn_gen"])


# ---------------------------------------------------------------------------- checkpoints
def global_rng_state() -> dict[str, Any]:
    """python / numpy (legacy global) / torch global RNG states as plain types and tensors."""
    version, internal, gauss = random.getstate()
    np_state = np.random.get_state()  # noqa: NPY002 (the global state, saved for completeness)
    return {
        "python": [version, list(internal), gauss],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
        "torch": torch.get_rng_state(),
    }


def set_global_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))  # noqa: NPY002
    torch.set_rng_state(state["torch"])


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write atomically: temp file in the same directory, fsync, os.replace (then fsync dir)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **payload}, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """torch.load(weights_only=True) with every failure turned into one CheckpointError line."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, TypeError,
            zipfile.BadZipFile, AttributeError, ImportError) as exc:
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ""
        raise CheckpointError(f"{path}: not a readable checkpoint "
                              f"({type(exc).__name__}{': ' + first if first else ''})") from None
    except Exception as exc:  # e.g. pickle.UnpicklingError from a foreign pickle
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__})"
                              ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a safeacc HMPO checkpoint")
    if data.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {data.get('version')} is not "
                              f"supported (expected {CHECKPOINT_VERSION})")
    for key in ("config", "learner"):
        if key not in data:
            raise CheckpointError(f"{path}: checkpoint lacks '{key}'")
    return data


# ---------------------------------------------------------------------------- evaluation
class HMPOController:
    """Deterministic HMPO policy as a `safeacc.controllers.Controller`: mean torque, most
    likely gear change."""

    def __init__(self, actor: Actor) -> None:
        self.actor = actor.eval()

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Stateless policy: nothing to reset."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.act_batch(np.asarray(obs, np.float32)[None])[0]

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions [n, 2] for observations [n, obs_dim] in one forward pass."""
        mean, _, logits = self.actor(torch.as_tensor(np.asarray(obs, np.float32)))
        return torch.stack([mean.clamp(-1.0, 1.0), logits.argmax(-1).float() - 1.0],
                           dim=-1).numpy().astype(np.float32)


def load_controller(path: str | Path) -> HMPOController:
    """Load a training checkpoint's online actor as a deterministic controller."""
    data = load_checkpoint(path)
    try:
        config = HMPOConfig.from_dict(dict(data["config"]))
        learner = data["learner"]
        actor = Actor(int(learner["obs_dim"]), config.hidden_sizes, config.activation,
                      config.init_std, config.min_std, config.min_gear_prob)
        actor.load_state_dict(learner["actor"])
    except (KeyError, TypeError, RuntimeError, ConfigError) as exc:
        raise CheckpointError(f"{path}: checkpoint does not hold a usable HMPO actor "
                              f"({type(exc).__name__})") from None
    return HMPOController(actor)
