"""Settings of a training run: the loop (`LoopConfig`), the run (`RunSettings`) and the profiles.

The agent's hyperparameters are `safeacc.agents.HMPOConfig`; the envs a run trains on are an
`EnvSpec`. All four are written to the run's config.json and into every checkpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from safeacc.agents.config import HMPOConfig
from safeacc.errors import ConfigError
from safeacc.settings import Settings

SAFETY_MODES = ("ecbf", "reward-shaping", "none")
MAX_REPLAY_CAPACITY = 10_000_000  # ~0.9 GB of replay, allocated up front (default 1 M)
MAX_NUM_ENVS = 256


def _need(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass
class LoopConfig(Settings):
    """How experience is collected and replayed, and how the run is checkpointed and logged."""

    # --- replay
    replay_capacity: int = 1_000_000  # transitions, over all envs
    # torque stored: "proposed" (the sample the policy drew, with its exact log-probability;
    # SPEC 5) | "applied" (the filter's output with the density at it: the older, inconsistent
    # choice, kept for comparison)
    replay_action: str = "proposed"
    # learning-signal cost per step on |applied - proposed| torque in action units (0 = off,
    # the paper's setting; the env's reward and every logged return are unchanged)
    intervention_cost: float = 0.0
    min_replay: int = 2_000  # transitions before the first update
    # --- collection and updates
    num_envs: int = 4
    steps_per_iteration: int = 16  # env steps of each env between learner phases
    updates_per_iteration: int = 4  # learner updates per phase (replay ratio ~ 15)
    max_episode_steps: int = 0  # 0 = run the drive cycle to its end
    # --- execution (may change on resume)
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
        for name in ("replay_capacity", "num_envs", "steps_per_iteration", "torch_threads",
                     "log_every", "keep_checkpoints", "bc_batch_size"):
            v = getattr(self, name)
            _need(isinstance(v, int) and v >= 1, f"{name} must be an integer >= 1, got {v}")
        for name in ("min_replay", "updates_per_iteration", "max_episode_steps", "demo_steps",
                     "bc_updates", "critic_pretrain_updates"):
            v = getattr(self, name)
            _need(isinstance(v, int) and v >= 0, f"{name} must be an integer >= 0, got {v}")
        _need(self.replay_capacity <= MAX_REPLAY_CAPACITY,
              f"replay_capacity must be <= {MAX_REPLAY_CAPACITY:,} transitions (85 bytes each), "
              f"got {self.replay_capacity:,}")
        _need(self.num_envs <= MAX_NUM_ENVS,
              f"num_envs must be <= {MAX_NUM_ENVS}, got {self.num_envs}")
        for name in ("bc_lr", "bc_std"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0,
                  f"{name} must be a finite number > 0, got {v}")
        _need(0.0 <= self.bc_gear_smoothing < 1.0,
              f"bc_gear_smoothing must be in [0, 1), got {self.bc_gear_smoothing}")
        _need(isinstance(self.intervention_cost, (int, float))
              and math.isfinite(self.intervention_cost) and self.intervention_cost >= 0,
              f"intervention_cost must be a finite number >= 0, got {self.intervention_cost}")
        _need(self.replay_action in ("applied", "proposed"),
              f"replay_action must be 'applied' or 'proposed', got '{self.replay_action}'")

    def check_against(self, agent: HMPOConfig) -> None:
        """What must hold between the loop and the agent (one Retrace window per env)."""
        _need(self.replay_capacity >= self.num_envs * (agent.retrace_steps + 1),
              "replay_capacity must hold at least one sequence per env")


# loop settings that change how a run executes, not what it learns: `--set` may change them
# when resuming (e.g. fewer torch threads on a busier machine)
RUNTIME_KEYS = frozenset({"torch_threads", "log_every", "keep_checkpoints"})
MAX_SEED = 2**31 - 1  # a run seeds torch and numpy from seed * 2 + k: well inside int64


@dataclass
class RunSettings(Settings):
    """What a run trains for and how long (hyperparameters: HMPOConfig and LoopConfig)."""

    safety: str = "ecbf"
    scenarios: tuple[str, ...] = ("urban-train", "highway-train")
    profile: str = "paper"
    steps: int = 300_000
    seed: int = 0
    checkpoint_every: int = 25_000
    agent: str = "hmpo"

    def __post_init__(self) -> None:
        self.scenarios = tuple(self.scenarios)
        _need(isinstance(self.steps, int) and self.steps >= 1,
              f"steps must be an integer >= 1, got {self.steps}")
        _need(isinstance(self.checkpoint_every, int) and self.checkpoint_every >= 1,
              f"checkpoint_every must be an integer >= 1, got {self.checkpoint_every}")
        _need(isinstance(self.seed, int) and self.seed >= 0,
              f"seed must be an integer >= 0, got {self.seed}")
        _need(all(isinstance(s, str) and s for s in self.scenarios),
              f"scenario names must be non-empty, got {self.scenarios}")
        _need(self.safety in SAFETY_MODES,
              f"safety must be one of {', '.join(SAFETY_MODES)}, got '{self.safety}'")
        _need(len(self.scenarios) >= 1, "a run needs at least one training scenario")
        for name, low in (("steps", 1), ("checkpoint_every", 1), ("seed", 0)):
            v = getattr(self, name)
            _need(isinstance(v, int) and not isinstance(v, bool) and v >= low,
                  f"{name} must be an integer >= {low}, got {v!r}")


@dataclass(frozen=True)
class Profile:
    """Run defaults and the agent / loop settings that differ from the defaults."""

    steps: int
    checkpoint_every: int
    scenarios: tuple[str, ...]
    overrides: dict[str, Any] = field(default_factory=dict)

    def configs(self) -> tuple[HMPOConfig, LoopConfig]:
        """(HMPOConfig, LoopConfig) with this profile's overrides applied."""
        agent = {k: v for k, v in self.overrides.items() if k in HMPOConfig.field_names()}
        loop = {k: v for k, v in self.overrides.items() if k in LoopConfig.field_names()}
        return HMPOConfig.from_dict(agent), LoopConfig.from_dict(loop)


# Both profiles raise the critic lr from Table 1's 1e-5 to 1e-4: measured (experiments/LOG.md),
# at 1e-5 the critic needs far more updates than two CPU cores give in an hour. The paper
# profile steps 32 envs in lockstep (16 per scenario) and makes one update per 16 env steps
# (each transition replayed ~15 times, as before 2026-12-15: half that learned half as fast per
# env step; experiments/LOG.md, session 7). It also starts the critic at the returns' scale
# (critic_init="mean_reward"; HMPOConfig keeps the paper's "zero"): on 3 seeds x the paper and
# eco rewards it was ahead at 150 k env steps in 6 of 6 pairs on validation return (+2..+25 %),
# and it kept an eco run from standing still (experiments/LOG.md, session 9).
PROFILES: dict[str, Profile] = {
    "quick": Profile(12_000, 4_000, ("highway-train",),
                     {"num_envs": 4, "steps_per_iteration": 8, "updates_per_iteration": 2,
                      "max_episode_steps": 1_000, "min_replay": 1_000,
                      "replay_capacity": 100_000, "critic_lr": 1e-4, "log_every": 25}),
    "paper": Profile(1_000_000, 50_000, ("urban-train", "highway-train"),
                     {"critic_lr": 1e-4, "num_envs": 32, "steps_per_iteration": 8,
                      "updates_per_iteration": 16, "min_replay": 8_192,
                      "critic_init": "mean_reward"}),
}
