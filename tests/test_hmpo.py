"""Hybrid MPO maths on tiny cases: E-step dual, gear enumeration, M-step KL bounds, Retrace."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Normal, kl_divergence
from torch.nn import functional as F

from safeacc.agents import losses as L
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import Duals, HMPOLearner
from safeacc.agents.networks import Actor, Critic, TwinCritic
from safeacc.agents.policy import HMPOController
from safeacc.agents.replay import SequenceReplay
from safeacc.errors import ConfigError
from safeacc.training.config import LoopConfig

torch.set_default_dtype(torch.float32)


def _candidates(seed: int = 0, n: int = 6, s: int = 5):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n * 3, s, generator=g, dtype=torch.float64) * 3.0
    logp_gear = torch.log_softmax(torch.randn(s, 3, generator=g, dtype=torch.float64), -1)
    return q, L.hybrid_log_prior(logp_gear, n), logp_gear


# ---------------------------------------------------------------------------- E-step
@pytest.mark.parametrize("eta0", [0.3, 1.0, 7.0])
def test_temperature_dual_gradient_is_eps_minus_kl(eta0: float) -> None:
    q, log_prior, _ = _candidates()
    eps = 0.1
    eta = torch.tensor(eta0, dtype=torch.float64, requires_grad=True)
    g = L.temperature_dual(q, log_prior, eta, eps)
    (grad,) = torch.autograd.grad(g, eta)
    w = L.e_step_weights(q, log_prior, eta)
    analytic = eps - L.nonparametric_kl(w, log_prior).mean()
    assert float(grad) == pytest.approx(float(analytic), rel=1e-9, abs=1e-12)


def test_temperature_dual_with_mask_uses_only_masked_states() -> None:
    q, log_prior, _ = _candidates(s=6)
    mask = torch.tensor([True, False, True, True, False, True])
    eta = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    (grad,) = torch.autograd.grad(L.temperature_dual(q, log_prior, eta, 0.1, mask), eta)
    kl = L.nonparametric_kl(L.e_step_weights(q, log_prior, eta), log_prior)
    assert float(grad) == pytest.approx(0.1 - float(kl[mask].mean()), rel=1e-9)


def test_temperature_dual_stable_for_huge_q() -> None:
    q, log_prior, _ = _candidates()
    eta = torch.tensor(1e-3, dtype=torch.float64, requires_grad=True)
    g = L.temperature_dual(q * 1e4, log_prior, eta, 0.1)  # exp(1e7) without log-sum-exp
    g.backward()
    assert torch.isfinite(g) and torch.isfinite(eta.grad)


def test_gear_enumeration_weights_sum_to_one() -> None:
    q, log_prior, logp_gear = _candidates(n=4, s=7)
    w = L.e_step_weights(q, log_prior, torch.tensor(0.5, dtype=torch.float64))
    assert torch.allclose(w.sum(0), torch.ones(7, dtype=torch.float64))
    marginal_gear = w.reshape(4, 3, 7).sum(0)
    assert torch.allclose(marginal_gear.sum(0), torch.ones(7, dtype=torch.float64))
    assert torch.allclose(torch.exp(log_prior).sum(0), torch.ones(7, dtype=torch.float64))


def test_gear_independent_q_keeps_the_prior_gear_distribution() -> None:
    q, log_prior, logp_gear = _candidates(n=4, s=7)
    q_no_gear = q.reshape(4, 3, 7)[:, :1].expand(4, 3, 7).reshape(12, 7)
    w = L.e_step_weights(q_no_gear, log_prior, torch.tensor(0.5, dtype=torch.float64))
    assert torch.allclose(w.reshape(4, 3, 7).sum(0).T, logp_gear.exp(), atol=1e-12)


def test_infinite_temperature_returns_the_prior() -> None:
    q, log_prior, _ = _candidates()
    w = L.e_step_weights(q, log_prior, torch.tensor(1e9, dtype=torch.float64))
    assert torch.allclose(w, log_prior.exp(), atol=1e-8)
    assert float(L.nonparametric_kl(w, log_prior).max()) < 1e-8


# ---------------------------------------------------------------------------- M-step
def test_decoupled_kls_match_torch_distributions() -> None:
    m0, s0 = torch.tensor([0.2, -0.5]), torch.tensor([0.3, 0.9])
    m1, s1 = torch.tensor([0.5, -0.1]), torch.tensor([0.2, 1.4])
    kl_mean, kl_std = L.gaussian_kl_decoupled(m0, s0, m1, s1)
    assert torch.allclose(kl_mean, kl_divergence(Normal(m0, s0), Normal(m1, s0)))
    assert torch.allclose(kl_std, kl_divergence(Normal(m0, s0), Normal(m0, s1)))
    p0 = torch.log_softmax(torch.tensor([[0.1, 2.0, -1.0]]), -1)
    p1 = torch.log_softmax(torch.tensor([[1.0, 0.0, 0.5]]), -1)
    assert torch.allclose(L.categorical_kl(p0, p1),
                          kl_divergence(Categorical(logits=p0), Categorical(logits=p1)))


def test_normal_log_prob_matches_torch() -> None:
    x, m, s = torch.tensor([0.3, 2.0]), torch.tensor([0.0, 1.5]), torch.tensor([0.5, 0.1])
    assert torch.allclose(L.normal_log_prob(x, m, s), Normal(m, s).log_prob(x))


def test_m_step_respects_kl_bounds_on_a_toy_problem() -> None:
    """A bandit whose best torque (0.5) and gear (+1) are far from the initial policy: the
    unconstrained MLE would jump there, the duals must hold each KL within its bound. The
    multipliers start at Table 1's 10 and have to move both ways (alpha_mean down, alpha_std
    up) to make the bounds active but satisfied."""
    torch.manual_seed(0)
    S, N = 32, 50
    cfg = HMPOConfig(init_temperature=0.1)
    obs = torch.randn(S, 4)
    actor = Actor(4, (32, 32), init_std=0.3)
    target = Actor(4, (32, 32), init_std=0.3)
    target.load_state_dict(actor.state_dict())
    duals = Duals(cfg)
    opt = torch.optim.Adam(actor.parameters(), lr=3e-3)
    dual_opt = torch.optim.Adam(duals.parameters(), lr=0.05)
    gear_bonus = torch.tensor([0.0, 0.5, 3.0])
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        t_mean, t_std, t_logits = target(obs)
        t_logp = torch.log_softmax(t_logits, -1)
        u = t_mean + t_std * torch.randn(N, S, generator=gen)
        q = (-20.0 * (u.clamp(-1, 1) - 0.5) ** 2).unsqueeze(1) + gear_bonus.view(1, 3, 1)
    log_prior = L.hybrid_log_prior(t_logp, N)
    w = L.e_step_weights(q.reshape(3 * N, S), log_prior, torch.tensor(0.05))
    bounds = {"mean": cfg.epsilon_mean, "std": cfg.epsilon_std, "gear": cfg.epsilon_gear}
    for _ in range(1000):
        mean, std, logits = actor(obs)
        m = L.m_step_losses(w.reshape(N, 3, S), u, t_mean, t_std, t_logp, mean, std,
                            torch.log_softmax(logits, -1))
        loss = m["loss_mean"] + m["loss_std"] + m["loss_gear"]
        for k, eps in bounds.items():
            penalty, dual = L.kl_penalty_and_dual_loss(m[f"kl_{k}"], duals.value(f"alpha_{k}"),
                                                       eps)
            loss = loss + penalty + dual
        opt.zero_grad()
        dual_opt.zero_grad()
        loss.backward()
        opt.step()
        dual_opt.step()
    with torch.no_grad():
        mean, std, logits = actor(obs)
        kl_mean, kl_std = L.gaussian_kl_decoupled(t_mean, t_std, mean, std)
        kl = {"mean": kl_mean.mean(), "std": kl_std.mean(),
              "gear": L.categorical_kl(t_logp, torch.log_softmax(logits, -1)).mean()}
        # moved towards the optimum...
        assert float(mean.mean()) > float(t_mean.mean()) + 0.1
        assert float(torch.softmax(logits, -1)[:, 2].mean()) > float(t_logp.exp()[:, 2].mean())
        for k, eps in bounds.items():  # ...each KL active and (approximately) within its bound
            assert 0.5 * eps < float(kl[k]) < 1.1 * eps, (k, float(kl[k]))
        assert float(duals.value("alpha_mean")) < 10.0 < float(duals.value("alpha_std"))


def test_duals_stay_positive() -> None:
    duals = Duals(HMPOConfig())
    with torch.no_grad():
        for p in duals.parameters():
            p.fill_(-1e4)
        for name in Duals.NAMES:
            assert float(duals.value(name)) > 0.0
        assert float(duals.value("alpha_gear")) == pytest.approx(1e-8)
    assert float(Duals(HMPOConfig()).value("alpha_mean").detach()) == pytest.approx(10.0, rel=1e-6)


def test_temperature_floor_holds_eta_while_its_dual_falls() -> None:
    """min_temperature adds a floor under eta alone: the dual may drive softplus(raw) to 0,
    eta stays at the floor; 0 (the default) is the paper's free dual to the bit."""
    duals = Duals(HMPOConfig(min_temperature=0.25))
    with torch.no_grad():
        duals.temperature.fill_(-1e4)
    assert float(duals.value("temperature").detach()) == pytest.approx(0.25)
    assert float(duals.value("alpha_mean").detach()) == pytest.approx(10.0, rel=1e-6)
    free = Duals(HMPOConfig())
    assert torch.equal(free.value("temperature"), F.softplus(free.temperature) + 1e-8)
    cfg = _tiny_config(min_temperature=0.5, dual_lr=1.0)
    learner = HMPOLearner(8, cfg, seed=2)
    replay = _filled_replay(learner, cfg)
    etas = [float(learner.update(replay.sample(cfg.batch_size))["dual/eta"]) for _ in range(8)]
    assert min(etas) >= 0.5 and float(learner.duals.value("temperature").detach()) < 1.5
    with pytest.raises(ConfigError, match="min_temperature"):
        HMPOConfig(min_temperature=-0.1)


# ---------------------------------------------------------------------------- Retrace
def _nstep(rewards, discounts, bootstrap):
    g = bootstrap
    for r, d in zip(reversed(rewards), reversed(discounts), strict=True):
        g = r + d * g
    return g


def test_retrace_is_the_n_step_return_on_policy_with_lambda_one() -> None:
    g = torch.Generator().manual_seed(0)
    B, T, gamma = 3, 15, 0.99
    r = torch.randn(B, T, generator=g, dtype=torch.float64)
    q_taken = torch.randn(B, T, generator=g, dtype=torch.float64)
    v_last = torch.randn(B, generator=g, dtype=torch.float64)
    # on policy the expected value at s_{t+1} seen along the sampled path is Q(s_{t+1}, a_{t+1})
    v_next = torch.cat([q_taken[:, 1:], v_last[:, None]], 1)
    disc = torch.full((B, T), gamma, dtype=torch.float64)
    valid = torch.ones(B, T, dtype=torch.bool)
    ret = L.retrace_targets(r, disc, q_taken, v_next, torch.zeros(B, T, dtype=torch.float64),
                            valid, lambda_=1.0)
    for b in range(B):
        for t in range(T):
            expect = _nstep(r[b, t:].tolist(), [gamma] * (T - t), float(v_last[b]))
            assert float(ret[b, t]) == pytest.approx(expect, rel=1e-12)


def test_retrace_termination_and_window_end() -> None:
    g = torch.Generator().manual_seed(1)
    T, gamma = 6, 0.9
    r = torch.randn(2, T, generator=g, dtype=torch.float64)
    q_taken = torch.randn(2, T, generator=g, dtype=torch.float64)
    v_next = torch.cat([q_taken[:, 1:], torch.randn(2, 1, generator=g, dtype=torch.float64)], 1)
    disc = torch.full((2, T), gamma, dtype=torch.float64)
    valid = torch.ones(2, T, dtype=torch.bool)
    disc[0, 3] = 0.0  # row 0 terminates at step 3: no bootstrap
    valid[0, 4:] = False
    valid[1, 4:] = False  # row 1 is truncated after step 3: bootstrap from V(s_4) alone
    v_next[1, 3] = 5.0
    ret = L.retrace_targets(r, disc, q_taken, v_next, torch.zeros(2, T, dtype=torch.float64),
                            valid)
    assert float(ret[0, 0]) == pytest.approx(_nstep(r[0, :4].tolist(), [gamma] * 3 + [0.0], 0.0))
    assert float(ret[1, 0]) == pytest.approx(_nstep(r[1, :4].tolist(), [gamma] * 4, 5.0))


def test_retrace_matches_a_naive_recursion_off_policy() -> None:
    rng = np.random.default_rng(2)
    B, T, gamma, lam = 4, 7, 0.97, 0.9
    r, q, v = (rng.normal(size=(B, T)) for _ in range(3))
    log_rho = rng.normal(size=(B, T))
    valid = np.ones((B, T), bool)
    valid[1, 5:] = False
    disc = np.full((B, T), gamma)
    disc[2, 2] = 0.0
    valid[2, 3:] = False
    ret = L.retrace_targets(*(torch.tensor(x) for x in (r, disc, q, v, log_rho, valid)), lam)
    c = lam * np.minimum(1.0, np.exp(log_rho))
    for b in range(B):
        def q_ret(t: int, b: int = b) -> float:
            corr = 0.0
            if t + 1 < T and valid[b, t + 1]:
                corr = c[b, t + 1] * (q_ret(t + 1) - q[b, t + 1])
            return r[b, t] + disc[b, t] * (v[b, t] + corr)
        for t in range(T):
            if valid[b, t]:
                assert float(ret[b, t]) == pytest.approx(q_ret(t), rel=1e-10)


def test_retrace_importance_weights_are_truncated_in_log_space() -> None:
    T = 3
    ones = torch.ones(1, T, dtype=torch.float64)
    valid = torch.ones(1, T, dtype=torch.bool)
    q_taken = torch.zeros(1, T, dtype=torch.float64)
    big = L.retrace_targets(ones, ones * 0.5, q_taken, ones * 0, torch.full((1, T), 800.0,
                            dtype=torch.float64), valid)  # exp(800) overflows; min(1, .) = 1
    on = L.retrace_targets(ones, ones * 0.5, q_taken, ones * 0, torch.zeros(1, T,
                           dtype=torch.float64), valid)
    assert torch.isfinite(big).all() and torch.allclose(big, on)


# ---------------------------------------------------------------------------- networks, learner
@pytest.mark.parametrize("kind", ["per_gear", "dueling", "onehot", "quadratic"])
def test_critic_enumeration_matches_forward(kind: str) -> None:
    torch.manual_seed(0)
    critic = Critic(8, (16, 16, 16), kind=kind)
    obs, u = torch.randn(5, 8), torch.randn(4, 5) * 2.0
    q = critic.enumerate_gears(obs, u)
    ref = torch.stack([torch.stack([critic(obs, u[n], torch.full((5,), k)) for k in range(3)])
                       for n in range(4)])
    assert torch.allclose(q, ref, atol=1e-6)
    with torch.no_grad():  # the in-place path
        assert torch.allclose(critic.enumerate_gears(obs, u), ref, atol=1e-6)


def _tiny_config(**kw) -> HMPOConfig:
    base = dict(hidden_sizes=(32, 32), num_samples=4, batch_size=4, retrace_steps=5,
                target_update_period=3)
    return HMPOConfig(**{**base, **kw})


def _filled_replay(learner: HMPOLearner, cfg: HMPOConfig, steps: int = 60) -> SequenceReplay:
    rng = np.random.default_rng(0)
    num_envs = 2
    replay = SequenceReplay(num_envs, 1000, 8, cfg.retrace_steps, seed=0)
    obs = rng.uniform(-1, 1, size=(num_envs, 8)).astype(np.float32)
    for _ in range(steps):
        out = learner.act(obs)
        nxt = np.clip(obs + 0.05 * rng.normal(size=obs.shape), -2, 2).astype(np.float32)
        term = rng.random(num_envs) < 0.05
        replay.add(obs, out.torque, out.gear, out.log_prob(out.torque), -np.abs(out.torque),
                   term, rng.random(num_envs) < 0.05, nxt)
        obs = nxt
    return replay


def test_uniform_torque_steps_are_drawn_and_priced_as_the_mixture_they_are() -> None:
    """uniform_torque_prob = p: about p of the torques are U(-1, 1) draws, the stored density
    is (1 - p) N + p U and integrates to one, and p = 0 leaves the behaviour's stream as it
    was."""
    from dataclasses import replace

    obs = np.random.default_rng(0).uniform(-1, 1, (4000, 8)).astype(np.float32)
    plain = HMPOLearner(8, _tiny_config(), seed=3).act(obs)
    cfg = replace(_tiny_config(), uniform_torque_prob=0.25)
    out = HMPOLearner(8, cfg, seed=3).act(obs)
    assert np.array_equal(out.mean, plain.mean) and np.array_equal(out.gear, plain.gear)
    moved = out.torque != plain.torque
    assert 0.22 < moved.mean() < 0.28 and np.all(np.abs(out.torque[moved]) <= 1.0)
    assert np.array_equal(HMPOLearner(8, replace(cfg, uniform_torque_prob=0.0), seed=3)
                          .act(obs).torque, plain.torque)
    grid = np.linspace(-3.0, 3.0, 600001)
    one = replace(out, mean=np.full_like(grid, float(out.mean[0])),
                  std=np.full_like(grid, float(out.std[0])),
                  logits=np.zeros((len(grid), 3), np.float32),
                  gear=np.ones(len(grid), np.int8))
    density = np.exp(one.log_prob(grid.astype(np.float32)) + np.log(3.0))  # gear marginal
    assert np.trapezoid(density, grid) == pytest.approx(1.0, abs=2e-3)
    z = (grid - out.mean[0]) / out.std[0]
    gauss = np.exp(-0.5 * z * z) / (out.std[0] * np.sqrt(2 * np.pi))
    inside = np.abs(grid) <= 1.0
    assert np.allclose(density[inside], 0.75 * gauss[inside] + 0.125, rtol=1e-4, atol=1e-6)
    assert np.allclose(density[~inside], 0.75 * gauss[~inside], rtol=1e-4, atol=1e-9)
    with pytest.raises(ConfigError, match="uniform_torque_prob"):
        HMPOConfig(uniform_torque_prob=1.0)


def test_act_log_prob_matches_torch_distributions() -> None:
    cfg = _tiny_config()
    learner = HMPOLearner(8, cfg, seed=3)
    out = learner.act(np.random.default_rng(0).uniform(-1, 1, (6, 8)).astype(np.float32))
    expect = (Normal(torch.tensor(out.mean), torch.tensor(out.std)).log_prob(
        torch.tensor(out.torque)) + Categorical(logits=torch.tensor(out.logits)).log_prob(
        torch.tensor(out.gear).long())).numpy()
    assert np.allclose(out.log_prob(out.torque), expect, atol=1e-5)
    act = out.env_action()
    assert act.shape == (6, 2) and act.dtype == np.float32
    assert np.all(np.abs(act[:, 0]) <= 1) and set(act[:, 1]) <= {-1.0, 0.0, 1.0}


def test_gear_probability_floor_holds_and_zero_is_the_plain_softmax() -> None:
    torch.manual_seed(0)
    plain = Actor(8, (16, 16))
    floored = Actor(8, (16, 16), min_gear_prob=0.01)
    floored.load_state_dict(plain.state_dict())
    with torch.no_grad():
        for head in (plain.gear_head, floored.gear_head):  # a near-deterministic head
            head.bias.copy_(torch.tensor([-30.0, 30.0, -30.0]))
        obs = torch.randn(64, 8)
        _, _, raw = plain(obs)
        _, _, logp = floored(obs)
    p = logp.exp()
    assert torch.allclose(p.sum(-1), torch.ones(64), atol=1e-6)
    assert p.min() >= 0.01 - 1e-7 and raw.softmax(-1).min() < 1e-20
    assert torch.equal(logp.argmax(-1), raw.argmax(-1))  # the deterministic gear is unchanged
    assert torch.allclose(torch.log_softmax(logp, -1), logp, atol=1e-6)  # already normalised
    with pytest.raises(ConfigError, match="min_gear_prob"):
        HMPOConfig(min_gear_prob=0.4)


@pytest.mark.parametrize("prior", ["policy", "uniform"])
def test_gear_prior_decides_whether_a_collapsed_gear_head_can_move(prior: str,
                                                                    monkeypatch) -> None:
    """With pi_old(g) as the E-step's gear prior a head that says "hold" with p ~ 1 gets
    E-step weights that say "hold" too (absorbing); with the uniform prior the weights follow
    Q, so the M-step is asked to move the head."""
    cfg = _tiny_config(gear_prior=prior)
    learner = HMPOLearner(8, cfg, seed=3)
    replay = _filled_replay(learner, cfg)
    with torch.no_grad():
        for actor in (learner.actor, learner.target_actor):
            actor.gear_head.weight.zero_()
            actor.gear_head.bias.copy_(torch.tensor([-30.0, 30.0, -30.0]))
    seen = []
    m_step = L.m_step_losses
    monkeypatch.setattr(L, "m_step_losses",
                        lambda w, *a, **k: seen.append(w.sum(0).detach()) or m_step(w, *a, **k))
    learner.update(replay.sample(cfg.batch_size))
    hold = seen[0][1]  # E-step weight of "hold" per state
    if prior == "policy":
        assert float(hold.min()) > 1 - 1e-6
    else:
        assert float(hold.max()) < 0.9
        assert torch.allclose(seen[0].sum(0), torch.ones_like(hold), atol=1e-5)
    with pytest.raises(ConfigError, match="gear_prior"):
        HMPOConfig(gear_prior="flat")


@pytest.mark.parametrize("critic", ["per_gear", "dueling", "onehot", "quadratic"])
def test_update_is_finite_deterministic_and_moves_targets_periodically(critic: str) -> None:
    cfg = _tiny_config(critic=critic)
    runs = []
    for _ in range(2):
        learner = HMPOLearner(8, cfg, seed=7)
        replay = _filled_replay(learner, cfg)
        stats = [learner.update(replay.sample(cfg.batch_size)) for _ in range(cfg.
                                                                          target_update_period)]
        runs.append((learner, stats))
    (a, sa), (b, sb) = runs
    for k in sa[-1]:
        assert math.isfinite(float(sa[-1][k])), k
        assert float(sa[-1][k]) == float(sb[-1][k]), k
    for pa, pt in zip(a.actor.parameters(), a.target_actor.parameters(), strict=True):
        assert torch.equal(pa, pt)  # copied at step == target_update_period
    assert a.steps == cfg.target_update_period


def test_controller_is_deterministic_mean_and_argmax() -> None:
    cfg = _tiny_config()
    learner = HMPOLearner(8, cfg, seed=0)
    ctrl = HMPOController(learner.actor)
    obs = np.zeros(8, np.float32)
    ctrl.reset(obs, {})
    a1, a2 = ctrl.act(obs, {}), ctrl.act(obs, {})
    assert a1.shape == (2,) and a1.dtype == np.float32 and np.array_equal(a1, a2)
    with torch.no_grad():
        mean, _, logits = learner.actor(torch.zeros(1, 8))
    assert a1[0] == pytest.approx(float(mean[0]), abs=1e-6)
    assert a1[1] == float(logits[0].argmax()) - 1.0


def test_config_validation_and_round_trip() -> None:
    cfg = HMPOConfig()
    assert (cfg.epsilon, cfg.epsilon_mean, cfg.epsilon_std, cfg.epsilon_gear) == (
        0.1, 0.1, 0.001, 0.1)
    assert (cfg.actor_lr, cfg.critic_lr, cfg.gamma, cfg.retrace_steps) == (1e-4, 1e-5, 0.99, 15)
    assert HMPOConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="gamma"):
        HMPOConfig(gamma=1.5)
    with pytest.raises(ConfigError, match="unknown"):
        HMPOConfig.from_dict({"learning_rate": 1.0})
    with pytest.raises(ConfigError, match="replay_action"):
        LoopConfig(replay_action="both")


def test_policy_warmup_trains_only_the_critic() -> None:
    cfg = _tiny_config(policy_warmup_updates=3)
    learner = HMPOLearner(8, cfg, seed=1)
    replay = _filled_replay(learner, cfg)
    actor0 = [p.clone() for p in learner.actor.parameters()]
    critic0 = [p.clone() for p in learner.critic.parameters()]
    for _ in range(3):
        learner.update(replay.sample(cfg.batch_size))
    assert all(torch.equal(a, b) for a, b in zip(actor0, learner.actor.parameters(),
                                                 strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, learner.critic.parameters(),
                                                     strict=True))
    learner.update(replay.sample(cfg.batch_size))
    assert not all(torch.equal(a, b) for a, b in zip(actor0, learner.actor.parameters(),
                                                     strict=True))


def test_gear_uniform_updates_hold_the_gear_head_uniform_then_release_it() -> None:
    """During `gear_uniform_updates` learner steps every gear change has probability 1/3 for
    acting and learning and the gear head gets no gradient; afterwards the head decides."""
    cfg = _tiny_config(gear_uniform_updates=3)
    learner = HMPOLearner(8, cfg, seed=5)
    replay = _filled_replay(learner, cfg)
    with torch.no_grad():
        learner.actor.gear_head.bias.copy_(torch.tensor([-5.0, 5.0, -5.0]))
    head = [p.clone() for p in learner.actor.gear_head.parameters()]
    alpha_gear = learner.duals.alpha_gear.detach().clone()
    obs = np.zeros((4, 8), np.float32)
    out = learner.act(obs)
    assert np.allclose(out.logits, 0.0)
    for _ in range(3):
        stats = learner.update(replay.sample(cfg.batch_size))
        assert float(stats["kl/gear"]) == 0.0
    for before, after in zip(head, learner.actor.gear_head.parameters(), strict=True):
        assert torch.equal(before, after)  # Adam moves nothing that had no gradient
    # nor the gear multiplier: with KL 0 its dual would only decay, releasing the head unbound
    assert torch.equal(learner.duals.alpha_gear.detach(), alpha_gear)
    out = learner.act(obs)  # steps == 3: released
    probs = torch.softmax(torch.as_tensor(out.logits), -1)
    assert float(probs[:, 1].min()) > 0.99
    with pytest.raises(ConfigError, match="gear_uniform_updates"):
        HMPOConfig(gear_uniform_updates=-1)


# ---------------------------------------------------------------------------- gear masks
def test_masked_gear_changes_are_never_sampled_and_get_no_e_step_weight() -> None:
    """A refused change has probability 0 in the behaviour policy, 0 weight in the E-step,
    no share of V(s'), and every log-probability stays finite."""
    cfg = _tiny_config()
    learner = HMPOLearner(8, cfg, seed=4)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (500, 8)).astype(np.float32)
    mask = np.ones((500, 3), dtype=bool)
    mask[:250, 0] = False  # downshift refused (lowest valid gear)
    mask[250:, 2] = False  # upshift refused (top gear)
    out = learner.act(obs, mask)
    assert not np.any(out.gear[:250] == 0) and not np.any(out.gear[250:] == 2)
    assert np.all(np.isfinite(out.log_prob(out.torque)))
    # E-step weights over (torque sample, gear) at masked states
    states = torch.as_tensor(obs[:8])
    m = torch.as_tensor(mask[:8])
    _, _, logits = learner.target_actor(states, m)
    logp = torch.log_softmax(logits, -1)
    assert torch.all(logp[~m] < -1e8) and torch.all(torch.isfinite(logp))
    q = torch.randn(cfg.num_samples * 3, 8) * 5.0
    w = L.e_step_weights(q, L.hybrid_log_prior(logp, cfg.num_samples), torch.tensor(1.0))
    w = w.reshape(cfg.num_samples, 3, 8).sum(0)  # [3, S]
    assert torch.all(w.T[~m] == 0.0)
    assert torch.allclose(w.sum(0), torch.ones(8))


def test_replay_stores_the_proposed_sample_with_its_exact_log_probability(tmp_path) -> None:
    """With the ECBF filter intervening, the replay holds the sample the policy drew (not the
    filter's output) and log mu is the behaviour policy's exact density at it: log N(u) +
    log Cat(g) with the refused gears masked, as torch.distributions computes it."""
    from safeacc.training import LoopConfig, RunSettings, Trainer

    agent = HMPOConfig(hidden_sizes=(32, 32), num_samples=4, batch_size=4, retrace_steps=5)
    loop = LoopConfig(num_envs=4, replay_capacity=4_000, min_replay=10**6,
                      steps_per_iteration=10, updates_per_iteration=0, torch_threads=1)
    settings = RunSettings(safety="ecbf", scenarios=("urban-train", "highway-train"),
                           profile="test", steps=200, checkpoint_every=10**6)
    trainer = Trainer(tmp_path, settings, agent, loop, show_progress=False)
    for _ in range(50):
        trainer.collect_step()
    d = trainer.replay.rows()
    obs = torch.as_tensor(d["obs"].reshape(-1, 8))
    mask = torch.as_tensor(d["gear_mask"].reshape(-1, 3))
    u = torch.as_tensor(d["torque"].reshape(-1))
    g = torch.as_tensor(d["gear"].reshape(-1)).long()
    with torch.no_grad():
        mean, std, logits = trainer.learner.actor(obs, mask)
    expect = Normal(mean, std).log_prob(u) + Categorical(logits=logits).log_prob(g)
    np.testing.assert_allclose(d["logmu"].reshape(-1), expect.numpy(), rtol=1e-5, atol=1e-5)
    assert np.abs(d["torque"]).max() > 0.0 and not np.all(mask.numpy())
    assert trainer.collector.cores[0].barrier is not None


def test_uncorrected_targets_ignore_the_behaviour_density() -> None:
    """retrace_correction="none": the critic's targets do not depend on log mu (c = lambda),
    while Retrace's do; both learners start from the same weights and batch."""
    targets = {}
    for corr in ("retrace", "none"):
        cfg = _tiny_config(retrace_correction=corr, critic_lr=1e-2)
        for shift in (0.0, -5.0):
            learner = HMPOLearner(8, cfg, seed=7)
            batch = _filled_replay(learner, cfg).sample(cfg.batch_size)
            batch["logmu"] = batch["logmu"] + shift  # behaviour less likely: pi/mu and c grow
            learner.update(batch)
            targets[corr, shift] = [p.detach().clone() for p in learner.critic.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(targets["none", 0.0], targets["none", -5.0],
                                                 strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(targets["retrace", 0.0],
                                                     targets["retrace", -5.0], strict=True))
    with pytest.raises(ConfigError, match="retrace_correction"):
        _tiny_config(retrace_correction="nstep")


def test_dueling_critic_is_value_plus_centred_advantages() -> None:
    """critic="dueling": Q_g = V + A_g - mean(A); the gear differences are A's alone and a
    step on the value output moves the three gears by the same amount."""
    torch.manual_seed(0)
    critic = Critic(8, (16, 16), kind="dueling")
    obs, u = torch.randn(6, 8), torch.randn(6)
    q = critic.all_gears(obs, u)
    h = critic.body(torch.cat([obs, u.clamp(-1, 1).unsqueeze(-1)], -1))
    a = critic.adv(h)
    assert torch.allclose(q.mean(-1), critic.out(h).squeeze(-1), atol=1e-6)
    assert torch.allclose(q[:, 2] - q[:, 1], a[:, 2] - a[:, 1], atol=1e-6)
    with pytest.raises(ConfigError, match="critic must be"):
        _tiny_config(critic="duel")


def test_quadratic_critic_is_concave_in_torque_around_a_per_state_peak() -> None:
    """critic="quadratic": Q_g(s, u) <= V_g(s) for every u, equal at the peak m_g(s), and
    the torque enters only through (clip(u) - m)^2: no torque input to the body."""
    torch.manual_seed(0)
    critic = Critic(8, (16, 16), kind="quadratic")
    obs = torch.randn(6, 8)
    h = critic.body(obs)
    v, peak = critic.out(h), 3.0 * torch.tanh(critic.peak(h))
    us = torch.linspace(-1.5, 1.5, 31).unsqueeze(-1).expand(31, 6)
    q = critic.enumerate_gears(obs, us)  # [31, 3, 6]
    assert (q <= v.T.unsqueeze(0) + 1e-6).all()
    at_peak = critic.all_gears(obs, peak[:, 0].clamp(-1, 1))[:, 0]
    assert torch.allclose(at_peak[peak[:, 0].abs() <= 1], v[peak[:, 0].abs() <= 1, 0])
    assert torch.equal(q[0], critic.enumerate_gears(obs, torch.full((1, 6), -1.0))[0])


def test_quadratic_critic_learns_a_torque_slope_that_changes_sign_across_states() -> None:
    """A torque slope whose sign is set by the state is within the quadratic layout's reach
    (V, P and m are functions of the state alone): regressed on Q = s_0 u, its Q(s, 0.5) -
    Q(s, -0.5) has the sign of s_0 at held-out states."""
    gen = torch.Generator().manual_seed(1)
    critic = Critic(4, (32, 32), kind="quadratic")
    opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
    for _ in range(400):
        obs = torch.randn(128, 4, generator=gen)
        u = torch.rand(128, generator=gen) * 2.0 - 1.0
        gear = torch.randint(0, 3, (128,), generator=gen)
        loss = ((critic(obs, u, gear) - obs[:, 0] * u) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    obs = torch.randn(200, 4, generator=gen)
    obs = obs[obs[:, 0].abs() > 0.3]
    with torch.no_grad():
        dq = (critic.all_gears(obs, torch.full((len(obs),), 0.5))
              - critic.all_gears(obs, torch.full((len(obs),), -0.5)))
    agree = (torch.sign(dq) == torch.sign(obs[:, :1])).float().mean()
    assert agree > 0.95, agree


@pytest.mark.parametrize("kind", ["per_gear", "onehot"])
def test_twin_critic_is_the_minimum_of_two_independent_members(kind: str) -> None:
    torch.manual_seed(0)
    twin = TwinCritic(8, (16, 16), kind=kind)
    a, b = twin.members
    assert not torch.equal(a.body[0].weight, b.body[0].weight)  # two initialisations
    obs, u, g = torch.randn(5, 8), torch.randn(5), torch.tensor([0, 1, 2, 1, 0])
    assert torch.equal(twin.all_gears(obs, u), torch.minimum(a.all_gears(obs, u),
                                                             b.all_gears(obs, u)))
    assert torch.equal(twin(obs, u, g), torch.minimum(a(obs, u, g), b(obs, u, g)))
    assert [q.tolist() for q in twin.each(obs, u, g)] == [a(obs, u, g).tolist(),
                                                          b(obs, u, g).tolist()]
    us = torch.randn(3, 5)
    assert torch.equal(twin.enumerate_gears(obs, us),
                       torch.minimum(a.enumerate_gears(obs, us), b.enumerate_gears(obs, us)))


def test_twin_critic_learner_trains_both_members_and_resumes_exactly() -> None:
    cfg = _tiny_config(twin_critic=True)
    learner = HMPOLearner(8, cfg, seed=3)
    assert isinstance(learner.critic, TwinCritic)
    assert isinstance(learner.target_critic, TwinCritic)
    replay = _filled_replay(learner, cfg)
    before = [p.detach().clone() for p in learner.critic.parameters()]
    for _ in range(2):
        learner.update(replay.sample(cfg.batch_size))
    moved = [not torch.equal(p, q) for p, q in zip(before, learner.critic.parameters(),
                                                   strict=True)]
    half = len(moved) // 2
    assert any(moved[:half]) and any(moved[half:])  # the loss reaches both members
    copy = HMPOLearner(8, cfg, seed=99)
    copy.load_state_dict(learner.state_dict())
    batch = replay.sample(cfg.batch_size)
    sa, sb = learner.update(batch), copy.update(batch)
    assert all(float(sa[k]) == float(sb[k]) for k in sa)
    # the default is the paper's one critic, with the same parameters as before
    assert isinstance(HMPOLearner(8, _tiny_config(), seed=3).critic, Critic)


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("kind", ["per_gear", "dueling", "quadratic"])
def test_critic_value_init_shifts_every_output_by_the_mean_reward_value(kind: str,
                                                                        twin: bool) -> None:
    """init_critic_value(r) adds r * reward_scale / (1 - gamma) to Q at every input, in the
    critic and its target alike (the learning starts at the returns' scale)."""
    cfg = _tiny_config(gamma=0.9, reward_scale=2.0, critic=kind, twin_critic=twin)
    learner = HMPOLearner(8, cfg, seed=1)
    obs, u = torch.randn(6, 8), torch.randn(6)
    before = learner.critic.all_gears(obs, u).detach()
    learner.init_critic_value(0.25)
    after = learner.critic.all_gears(obs, u).detach()
    assert torch.allclose(after - before, torch.full_like(before, 0.25 * 2.0 / 0.1), atol=1e-5)
    assert torch.equal(learner.target_critic.all_gears(obs, u), after)
    with pytest.raises(ConfigError, match="critic_init"):
        _tiny_config(critic_init="mc")


def test_the_actors_default_initial_std_is_the_configs() -> None:
    """Actor(...) built directly started at std 0.5 where the config (SPEC 4) says 0.2."""
    torch.manual_seed(0)
    _, std, _ = Actor(4, (8, 8))(torch.randn(64, 4))
    # the std head starts at weights within +-1e-3 of zero: std within ~1 % of init + min
    assert torch.allclose(std, torch.full_like(std, HMPOConfig().init_std + 1e-3), rtol=0.02)
