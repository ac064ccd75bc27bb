"""Hybrid MPO (paper section III, Table 1): the learner.

Reading order: `Duals` (the Lagrange multipliers, softplus-parameterised), `HMPOLearner.act`
(behaviour policy), `HMPOLearner.update` (Retrace critic step, E-step, M-step). The maths is in
`losses`, the networks in `networks`, the hyperparameters in `config.HMPOConfig`.

The hybrid action is (u, g): u ~ N(mean, std) an unbounded normalised torque (the env gets
clip(u, -1, 1)) and g ~ Cat over the gear changes {-1, 0, +1} (env action[1] = g - 1).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from safeacc.agents import losses as L
from safeacc.agents.config import HMPOConfig
from safeacc.agents.networks import NUM_GEARS, Actor, Critic, TwinCritic, apply_mask


def _inv_softplus(y: float) -> float:
    return float(y + math.log(-math.expm1(-y)))  # log(exp(y) - 1), stable for large y


class Duals(torch.nn.Module):
    """Temperature eta and the KL multipliers alpha_mean, alpha_std, alpha_gear.

    Each is softplus(raw) + 1e-8: positive whatever the optimiser does to `raw`; the
    temperature adds `config.min_temperature` (its floor)."""

    NAMES = ("temperature", "alpha_mean", "alpha_std", "alpha_gear")

    def __init__(self, config: HMPOConfig) -> None:
        super().__init__()
        init = (config.init_temperature, config.init_alpha_mean, config.init_alpha_std,
                config.init_alpha_gear)
        for name, value in zip(self.NAMES, init, strict=True):
            self.register_parameter(name, torch.nn.Parameter(
                torch.tensor(_inv_softplus(value), dtype=torch.float32)))
        self.floor = {"temperature": float(config.min_temperature)}

    def value(self, name: str) -> torch.Tensor:
        return F.softplus(getattr(self, name)) + 1e-8 + self.floor.get(name, 0.0)


def env_action(torque: np.ndarray, gear: np.ndarray) -> np.ndarray:
    """[E, 2] Box action of torque samples u and gear indices: clip(u, -1, 1), index - 1."""
    return np.stack([np.clip(torque, -1.0, 1.0), gear.astype(np.float32) - 1.0],
                    axis=-1).astype(np.float32)


@dataclass
class ActOutput:
    """What the behaviour policy did for a batch of envs (numpy, leading dim = envs)."""

    torque: np.ndarray  # unbounded sample u (the env gets clip(u, -1, 1))
    gear: np.ndarray  # index 0..2 (change -1, 0, +1)
    mean: np.ndarray
    std: np.ndarray
    logits: np.ndarray
    uniform_prob: float = 0.0  # weight of the U(-1, 1) torque component in the behaviour

    def env_action(self) -> np.ndarray:
        """[E, 2] Box action: clipped torque, gear index mapped to -1, 0, +1."""
        return env_action(self.torque, self.gear)

    def log_prob(self, torque: np.ndarray) -> np.ndarray:
        """log mu(torque, gear) = log N(torque; mean, std) + log Cat(gear), per env: the exact
        density of the sample the policy drew (refused gear changes masked out of Cat); with
        a uniform component p, the torque's density is (1 - p) N + p U(-1, 1)."""
        z = (torque - self.mean) / self.std
        lp_u = -0.5 * z * z - np.log(self.std) - 0.5 * L.LOG_2PI
        p = self.uniform_prob
        if p > 0.0:
            inside = np.abs(torque) <= 1.0
            with np.errstate(divide="ignore"):
                lp_uni = np.where(inside, np.log(p / 2.0), -np.inf)
            lp_u = np.logaddexp(np.log1p(-p) + lp_u, lp_uni)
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
        self.critic = (TwinCritic if c.twin_critic else Critic)(
            obs_dim, c.hidden_sizes, c.activation, c.critic)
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
    def act(self, obs: np.ndarray, gear_mask: np.ndarray | None = None) -> ActOutput:
        """Sample the behaviour policy (online actor) for a batch of observations [E, D];
        `gear_mask` [E, 3] says which gear changes the gearbox would carry out."""
        self._set_gear_mode()
        m = (None if gear_mask is None or not self.config.gear_mask
             else torch.as_tensor(np.asarray(gear_mask, dtype=bool)))
        mean, std, logits = self.actor(torch.as_tensor(obs, dtype=torch.float32), m)
        u = mean + std * torch.randn(mean.shape, generator=self.act_gen)
        gear = torch.multinomial(torch.softmax(logits, -1), 1, generator=self.act_gen)[:, 0]
        p = self.config.uniform_torque_prob
        if p > 0.0:  # drawn after the Gaussian so that p = 0 keeps the random stream
            pick = torch.rand(mean.shape, generator=self.act_gen) < p
            u = torch.where(pick, 2.0 * torch.rand(mean.shape, generator=self.act_gen) - 1.0, u)
        return ActOutput(u.numpy(), gear.numpy().astype(np.int8), mean.numpy(), std.numpy(),
                         logits.numpy(), p)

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
        gmask = (torch.as_tensor(batch["gear_mask"]).reshape(-1, NUM_GEARS)
                 if c.gear_mask and "gear_mask" in batch else None)  # [B(T+1), 3]: s_0, s'
        discount = c.gamma * (~terminated).float()
        # states used for policy improvement: window start, then every valid non-terminal s'
        state_mask = torch.cat([torch.ones(B, 1, dtype=torch.bool), valid & ~terminated], 1)
        states = obs.reshape(B * T1, D)
        mask = state_mask.reshape(-1)
        N, S = c.num_samples, B * T1

        # ---- target policy samples and their Q (shared by Retrace and the E-step)
        with torch.no_grad():
            t_mean, t_std, t_logits = self.target_actor(states, gmask)  # [S]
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
            log_rhos = lp_u + lp_g - logmu
            targets = L.retrace_targets(
                reward, discount, q_taken_target, v[:, 1:],
                log_rhos if c.retrace_correction == "retrace" else torch.zeros_like(log_rhos),
                valid, c.retrace_lambda)

        # ---- critic: regress Q(s_t, a_t) on the Retrace targets
        qs = self.critic.each(step_states, torque, gear)
        critic_loss = L.critic_loss(qs, targets, valid)
        q = torch.stack(qs).min(0).values
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), c.grad_clip)
        self.critic_opt.step()

        # ---- E-step: weights over N torque samples x 3 gears, temperature dual
        eta = self.duals.value("temperature")
        q_flat = q_samples.reshape(N * NUM_GEARS, S)
        gear_prior = (t_logp_gear if c.gear_prior == "policy"
                      else torch.log_softmax(apply_mask(torch.zeros_like(t_logp_gear), gmask),
                                             -1))
        log_prior = L.hybrid_log_prior(gear_prior, N)
        weights = L.e_step_weights(q_flat, log_prior, eta)
        loss_eta = L.temperature_dual(q_flat, log_prior, eta, c.epsilon, mask)

        # ---- M-step: weighted maximum likelihood under decoupled KL bounds
        mean, std, logits = self.actor(states, gmask)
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
                # the target policy's value at the improvement states (padding, next-episode
                # and post-termination rows and refused gears left out)
                "q/sampled_mean": L.masked_mean(v.reshape(-1), mask),
                "policy/std": L.masked_mean(std, mask),
                "policy/gear_entropy": L.masked_mean(
                    -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1), mask),
                "retrace/c_mean": L.masked_mean(torch.exp(torch.clamp(
                    log_rhos, max=0.0)), valid),
            }

    @torch.no_grad()
    def init_critic_value(self, mean_reward: float) -> None:
        """Shift the critic (and its target) by mean_reward * reward_scale / (1 - gamma): the
        value of earning the mean reward forever, so the first targets are at the right scale."""
        c = self.config
        self.critic.shift_(mean_reward * c.reward_scale / (1.0 - c.gamma))
        self.target_critic.load_state_dict(self.critic.state_dict())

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
