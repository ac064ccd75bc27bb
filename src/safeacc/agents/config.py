"""`HMPOConfig`: every hyperparameter of the hybrid MPO agent (Table 1's values as defaults).

The training loop's settings (envs, replay size, update ratio, checkpoints, warm start) are
`safeacc.training.LoopConfig`; both are saved with every run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from safeacc.errors import ConfigError
from safeacc.settings import Settings


def _need(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass
class HMPOConfig(Settings):
    """Networks, MPO, Retrace: what the learner is (saved with each run and checkpoint)."""

    # --- networks (paper: 3 hidden layers of 256 for actor torso and critic)
    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    activation: str = "elu"
    # initial torque std (normalised units): with the env's truck action map, at a 9 t 25 m/s
    # cruise in gear 10 one std is +0.11 / -0.72 m/s^2 (docs/agent.md)
    init_std: float = 0.2
    min_std: float = 1e-3
    # probability that a behaviour step's torque is drawn uniformly from [-1, 1] instead of
    # from the Gaussian (the stored log-probability is the mixture's, so Retrace stays exact):
    # one-step torque contrasts far wider than the std, against a critic whose torque slope is
    # otherwise read off the policy's own narrow samples (a probe, experiments/LOG.md s. 22)
    uniform_torque_prob: float = 0.0
    # floor on each gear change's probability (min_std's analogue; 0 = plain softmax): keeps
    # shifts sampled after the gear head collapses to "hold" (experiments/LOG.md, session 3)
    min_gear_prob: float = 0.0
    # prior over the enumerated gears in the E-step: "policy" = pi_old(g) (MPO as written; a
    # collapsed gear head then stays collapsed), "uniform" = 1/3 each, so the E-step's gear
    # weights follow Q alone and the KL bound epsilon_gear sets how fast the head may follow
    gear_prior: str = "policy"
    # learner updates during which every gear change has probability 1/3 (behaviour, target
    # and E-step prior; the gear head untrained), so the critic and the torque head see every
    # gear at every speed before the head may commit (not in the paper)
    gear_uniform_updates: int = 0
    # critic layout: "per_gear" Q(s, T) with one output per gear change (one pass values all
    # three; SPEC 6 allows it), "dueling" the same as V(s, T) + centred gear advantages (a
    # probe, docs/agent.md), "onehot" Q(s, T, onehot(g)) (the paper's, 3 passes) or
    # "quadratic" V_g(s) - P_g(s) (T - m_g(s))^2 / 2 (NAF's: a torque slope per state; a probe)
    critic: str = "per_gear"
    # two critics of that layout, valued by their minimum in the targets and the E-step
    # (clipped double Q, Fujimoto et al. 2018; not in the paper): against an actor that climbs
    # its one critic's error (a probe, experiments/LOG.md session 20)
    twin_critic: bool = False
    # mask the gear changes the gearbox would refuse (info["gear_mask"]) in the behaviour,
    # target and online policies and the E-step; policies trained before masks had none
    gear_mask: bool = True
    # initial value of the critic's outputs: "zero" (PyTorch's init, the paper's) or
    # "mean_reward": the output biases set to mean(r) / (1 - gamma) over the replay at the first
    # update, so the critic starts at the scale of the returns instead of ramping up to it
    # through hundreds of target copies (a probe, experiments/LOG.md session 8)
    critic_init: str = "zero"
    # --- MPO (Table 1)
    gamma: float = 0.99
    # torque samples per state in the E-step (x 3 enumerated gears = 30 candidates); 10 rather
    # than 20 halves the update (benchmarks/bench_train.py)
    num_samples: int = 10
    epsilon: float = 0.1  # temperature dual bound, KL(q || pi_old)
    epsilon_mean: float = 0.1
    epsilon_std: float = 0.001
    epsilon_gear: float = 0.1
    init_temperature: float = 1.0
    # floor under the temperature eta (0: the paper's free dual). The E-step weighs samples by
    # exp(Q / eta) whatever the size of Q's differences, so a critic whose torque differences
    # err by more than eta steers the actor by its error; a floor at that error makes smaller
    # differences weigh little (not in the paper; a probe, experiments/LOG.md session 21)
    min_temperature: float = 0.0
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
    # off-policy correction of the critic's multi-step targets: "retrace" (c = lambda min(1,
    # pi/mu), the paper's) or "none" (c = lambda: uncorrected n-step returns within the window,
    # biased towards the behaviour policy but with backups that are not cut; a probe, LOG.md)
    retrace_correction: str = "retrace"
    batch_size: int = 16  # sequences per update: 16 x 15 = 240 transitions, 16 x 16 states
    reward_scale: float = 1.0

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError on a value outside its valid range."""
        _need(len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
              f"hidden_sizes must be positive, got {self.hidden_sizes}")
        _need(self.activation in ("elu", "relu", "tanh"),
              f"activation must be elu, relu or tanh, got '{self.activation}'")
        _need(0.0 < self.gamma <= 1.0, f"gamma must be in (0, 1], got {self.gamma}")
        _need(0.0 <= self.retrace_lambda <= 1.0,
              f"retrace_lambda must be in [0, 1], got {self.retrace_lambda}")
        for name in ("epsilon", "epsilon_mean", "epsilon_std", "epsilon_gear", "init_std",
                     "min_std", "init_temperature", "init_alpha_mean", "init_alpha_std",
                     "init_alpha_gear", "actor_lr", "critic_lr", "dual_lr", "grad_clip",
                     "reward_scale"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0,
                  f"{name} must be a finite number > 0, got {v}")
        _need(isinstance(self.min_temperature, (int, float))
              and math.isfinite(self.min_temperature) and self.min_temperature >= 0,
              f"min_temperature must be a finite number >= 0, got {self.min_temperature}")
        for name in ("num_samples", "target_update_period", "retrace_steps", "batch_size"):
            v = getattr(self, name)
            _need(isinstance(v, int) and v >= 1, f"{name} must be an integer >= 1, got {v}")
        for name in ("policy_warmup_updates", "gear_uniform_updates"):
            v = getattr(self, name)
            _need(isinstance(v, int) and v >= 0, f"{name} must be an integer >= 0, got {v}")
        _need(isinstance(self.uniform_torque_prob, (int, float))
              and 0.0 <= self.uniform_torque_prob < 1.0,
              f"uniform_torque_prob must be in [0, 1), got {self.uniform_torque_prob}")
        _need(isinstance(self.min_gear_prob, (int, float)) and 0.0 <= self.min_gear_prob < 1 / 3,
              f"min_gear_prob must be in [0, 1/3), got {self.min_gear_prob}")
        _need(self.critic in ("per_gear", "dueling", "onehot", "quadratic"),
              f"critic must be 'per_gear', 'dueling', 'onehot' or 'quadratic', "
              f"got '{self.critic}'")
        _need(self.critic_init in ("zero", "mean_reward"),
              f"critic_init must be 'zero' or 'mean_reward', got '{self.critic_init}'")
        _need(self.critic_init != "mean_reward" or self.gamma < 1.0,
              "critic_init 'mean_reward' shifts the critic by mean_reward / (1 - gamma): it "
              f"needs gamma < 1, got {self.gamma}")
        _need(self.retrace_correction in ("retrace", "none"),
              f"retrace_correction must be 'retrace' or 'none', got '{self.retrace_correction}'")
        _need(self.gear_prior in ("policy", "uniform"),
              f"gear_prior must be 'policy' or 'uniform', got '{self.gear_prior}'")
