"""The maths of hybrid MPO as pure functions of tensors (no networks, no state).

Shapes: S states, A candidate actions per state (A = N sampled torques x 3 enumerated gears),
B sequences of T steps. Everything a dual variable multiplies is passed in already positive
(the softplus lives with the parameters, see `hmpo.Duals`).

References: Abdolmaleki et al. 2018 (MPO, decoupled KL), Neunert et al. 2020 (hybrid MPO),
Munos et al. 2016 (Retrace); the layout follows Acme's MPO loss.
"""

from __future__ import annotations

import math

import torch

LOG_2PI = math.log(2.0 * math.pi)


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of `x` over the entries where `mask` is true (all entries without a mask)."""
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def normal_log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, std^2), elementwise (broadcasting)."""
    z = (x - mean) / std
    return -0.5 * z * z - torch.log(std) - 0.5 * LOG_2PI


# ---------------------------------------------------------------------------- E-step
def hybrid_log_prior(logp_gear: torch.Tensor, num_samples: int) -> torch.Tensor:
    """log prior mass of the N x G candidates (N torque samples drawn from pi_old, every gear
    enumerated): log(1/N) + log pi_old(g|s). logp_gear [S, G] -> [N * G, S], sample-major."""
    S, G = logp_gear.shape
    prior = logp_gear.T.unsqueeze(0) - math.log(num_samples)  # [1, G, S]
    return prior.expand(num_samples, G, S).reshape(num_samples * G, S)


def e_step_weights(q: torch.Tensor, log_prior: torch.Tensor, eta: torch.Tensor) -> torch.Tensor:
    """Non-parametric policy q(a|s) ∝ prior(a|s) exp(Q(s,a)/eta) over the A candidates.

    q, log_prior: [A, S]; `log_prior` is log of the candidates' prior mass (for N torque samples
    x 3 enumerated gears: -log N + log pi_old(gear)), so each column of the result sums to 1.
    Gradients are stopped: the weights are targets for the M-step."""
    return torch.softmax(q.detach() / eta.detach() + log_prior.detach(), dim=0)


def temperature_dual(q: torch.Tensor, log_prior: torch.Tensor, eta: torch.Tensor,
                     epsilon: float, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Convex dual of the E-step, g(eta) = eta eps + eta E_s log sum_a prior(a|s) e^{Q/eta}.

    Uses log-sum-exp for stability; Q is stop-gradient, so only eta is trained. Its derivative
    is eps - E_s KL(q_s || prior_s), which is what drives eta to meet the bound."""
    lse = torch.logsumexp(q.detach() / eta + log_prior.detach(), dim=0)  # [S]
    return eta * (epsilon + masked_mean(lse, mask))


def nonparametric_kl(weights: torch.Tensor, log_prior: torch.Tensor) -> torch.Tensor:
    """KL(q_s || prior_s) per state for weights [A, S] (zero weights contribute nothing)."""
    logw = torch.log(weights.clamp(min=1e-30))
    return torch.where(weights > 0, weights * (logw - log_prior), torch.zeros_like(weights)).sum(0)


# ---------------------------------------------------------------------------- M-step
def gaussian_kl_decoupled(mean_old: torch.Tensor, std_old: torch.Tensor, mean: torch.Tensor,
                          std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Decoupled KL(pi_old || pi): the mean part with the std fixed at the old one, and the std
    part with the mean fixed at the old one (Abdolmaleki 2018). Per state."""
    kl_mean = (mean - mean_old) ** 2 / (2.0 * std_old**2)
    kl_std = torch.log(std / std_old) + std_old**2 / (2.0 * std**2) - 0.5
    return kl_mean, kl_std


def categorical_kl(logp_old: torch.Tensor, logp: torch.Tensor) -> torch.Tensor:
    """KL(Cat_old || Cat) over the last axis, from log-probabilities."""
    return (logp_old.exp() * (logp_old - logp)).sum(-1)


def m_step_losses(weights: torch.Tensor, torques: torch.Tensor, mean_old: torch.Tensor,
                  std_old: torch.Tensor, logp_gear_old: torch.Tensor, mean: torch.Tensor,
                  std: torch.Tensor, logp_gear: torch.Tensor,
                  mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Weighted maximum likelihood for the factorised policy N(torque) x Cat(gear).

    weights: [N, G, S] joint E-step weights (sum 1 per state); torques: [N, S] samples;
    *_old from the target policy (constants), the rest from the online policy: [S] or [S, G].
    Because log pi(u, g) = log N(u) + log Cat(g), the joint MLE splits into a torque part with
    the weights' torque marginal and a gear part with their gear marginal. The torque part is
    decoupled: the mean is fitted with the old std, the std with the old mean.
    Returns the three cross-entropies and the three KL(old || online) (masked means)."""
    weights = weights.detach()
    w_torque = weights.sum(1)  # [N, S]
    w_gear = weights.sum(0).transpose(0, 1)  # [S, G]
    mean_old, std_old, logp_gear_old = mean_old.detach(), std_old.detach(), logp_gear_old.detach()
    ll_mean = (w_torque * normal_log_prob(torques, mean, std_old)).sum(0)
    ll_std = (w_torque * normal_log_prob(torques, mean_old, std)).sum(0)
    ll_gear = (w_gear * logp_gear).sum(-1)
    kl_mean, kl_std = gaussian_kl_decoupled(mean_old, std_old, mean, std)
    return {
        "loss_mean": -masked_mean(ll_mean, mask),
        "loss_std": -masked_mean(ll_std, mask),
        "loss_gear": -masked_mean(ll_gear, mask),
        "kl_mean": masked_mean(kl_mean, mask),
        "kl_std": masked_mean(kl_std, mask),
        "kl_gear": masked_mean(categorical_kl(logp_gear_old, logp_gear), mask),
    }


def kl_penalty_and_dual_loss(kl: torch.Tensor, alpha: torch.Tensor, epsilon: float
                             ) -> tuple[torch.Tensor, torch.Tensor]:
    """Lagrangian split: alpha * KL trains the policy (alpha constant), alpha * (eps - KL)
    trains alpha (KL constant): alpha grows while KL > eps and shrinks towards 0 otherwise."""
    return alpha.detach() * kl, alpha * (epsilon - kl.detach())


# ---------------------------------------------------------------------------- critic
def critic_loss(qs: list[torch.Tensor], targets: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sum over the critic's members (one, or two for a twin) of 0.5 (Q - target)^2, each a
    masked mean: every member regresses the same targets."""
    return torch.stack([0.5 * masked_mean((q - targets) ** 2, mask) for q in qs]).sum()


# ---------------------------------------------------------------------------- Retrace
def retrace_targets(rewards: torch.Tensor, discounts: torch.Tensor, q_taken: torch.Tensor,
                    v_next: torch.Tensor, log_rhos: torch.Tensor, valid: torch.Tensor,
                    lambda_: float = 1.0) -> torch.Tensor:
    """Retrace(lambda) targets for every step of B sequences of T steps (all [B, T]).

    Q_ret(t) = r_t + d_t [ V(s_{t+1}) + c_{t+1} (Q_ret(t+1) - Q(s_{t+1}, a_{t+1})) ],
    c = lambda min(1, pi/mu) computed in log space, d_t = gamma (0 after a termination),
    V(s_{t+1}) = E_pi Q_target(s_{t+1}, .), Q(s_{t+1}, a_{t+1}) = Q_target at the replayed action.
    The correction is used only when step t+1 is valid (same episode, already written); at the
    end of a window or episode the target bootstraps with V alone (truncation keeps d_t = gamma).
    Entries where `valid` is false are meaningless and must be masked by the caller."""
    c = lambda_ * torch.exp(torch.clamp(log_rhos, max=0.0))
    T = rewards.shape[1]
    out = torch.empty_like(rewards)
    carry = torch.zeros_like(rewards[:, 0])  # c_{t+1} (Q_ret(t+1) - Q(t+1)), 0 past the end
    for t in range(T - 1, -1, -1):
        out[:, t] = rewards[:, t] + discounts[:, t] * (v_next[:, t] + carry)
        cont = valid[:, t].to(rewards.dtype)
        carry = cont * c[:, t] * (out[:, t] - q_taken[:, t])
    return out
