"""`safeacc train`: hybrid MPO on the truck ACC env, with the ECBF filter or reward shaping.

The loop is synchronous and deterministic (same seed, same numbers): `num_envs` envs step in
lockstep for `steps_per_iteration` steps with the behaviour policy, then the learner makes
`updates_per_iteration` updates on replayed 15-step sequences. Checkpoints are taken only
between iterations and hold everything needed to continue exactly: networks, optimisers, duals,
the whole replay, every RNG and, for the episodes in progress, the reset seed and the actions
sent so far (on resume each env is reset with that seed and the actions are replayed, which
rebuilds its state bit for bit).

Output directory: config.json, progress.csv (one row per finished episode), tb/ (TensorBoard),
checkpoint_<step>.pt (full, the newest `keep_checkpoints`), policy.pt (actor only, for
`safeacc evaluate --controller rl --checkpoint DIR/policy.pt`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.errors import CheckpointError, ConfigError
from safeacc.evaluate import positive_int
from safeacc.io import atomic_write_text

SAFETY_MODES = ("ecbf", "reward-shaping", "none")

# A profile = run defaults + HMPOConfig overrides (the config defaults are Table 1's values).
# Both profiles raise the critic lr from Table 1's 1e-5 to 1e-4: measured (docs/agent.md), at
# 1e-5 the critic needs far more updates than two CPU cores give in an hour.
PROFILES: dict[str, dict[str, Any]] = {
    "quick": {
        "steps": 12_000, "checkpoint_every": 4_000, "scenarios": ("highway-train",),
        "config": {"num_envs": 2, "max_episode_steps": 1_000, "min_replay": 1_000,
                   "replay_capacity": 100_000, "critic_lr": 1e-4, "log_every": 25},
    },
    "paper": {
        "steps": 300_000, "checkpoint_every": 25_000,
        "scenarios": ("urban-train", "highway-train"),
        "config": {"critic_lr": 1e-4},
    },
}

CSV_COLUMNS = (
    "step", "episode", "env", "scenario", "episode_steps", "episode_return", "mpg",
    "violations", "collisions", "interventions", "infeasible", "mean_inrange_gap_m",
    "min_gap_m", "shifts", "inrange_fraction", "speed_error_out_of_range_mps", "terminated",
    "learner_updates", "total_violations",
    "total_collisions", "wall_time_s", "behaviour",
)


@dataclass
class RunSettings:
    """What a run trains on and for how long (the hyperparameters are in HMPOConfig)."""

    safety: str = "ecbf"
    scenarios: tuple[str, ...] = ("urban-train", "highway-train")
    profile: str = "paper"
    steps: int = 300_000
    seed: int = 0
    checkpoint_every: int = 25_000
    agent: str = "hmpo"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["scenarios"] = list(self.scenarios)
        return d


# ---------------------------------------------------------------------------- environments
def make_env(scenario: str, safety: str, max_episode_steps: int = 0, **overrides: Any) -> Any:
    """The training env: ECBF-filtered with the paper reward, or unfiltered with the shaping
    (-1 below z0, -10 on collision) or the paper reward. `overrides` go to TruckACCEnv."""
    from safeacc.envs import TruckACCEnv

    if safety not in SAFETY_MODES:
        raise ConfigError(f"safety must be one of {', '.join(SAFETY_MODES)}, got '{safety}'")
    env: Any = TruckACCEnv(scenario, reward="shaping" if safety == "reward-shaping" else "paper",
                           **overrides)
    if safety == "ecbf":
        from safeacc.safety import SafetyFilter

        env = SafetyFilter(env)
    if max_episode_steps:
        from gymnasium.wrappers import TimeLimit

        env = TimeLimit(env, max_episode_steps)
    return env


def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """Reset seed of an env's k-th episode (independent streams, reproducible on resume)."""
    return int(np.random.SeedSequence([seed, env_index, episode]).generate_state(1)[0])


class EnvSlot:
    """One of the lockstep envs: its current episode, the actions sent and running stats."""

    def __init__(self, index: int, settings: RunSettings, max_episode_steps: int,
                 factory: Callable[[str, str, int], Any]) -> None:
        self.index, self.settings, self.max_steps = index, settings, max_episode_steps
        self.factory = factory
        self.envs: dict[str, Any] = {}
        self.episode = -1  # incremented by start_episode
        self.behaviour = "hmpo"  # "pid" while the slot drives demonstrations

    def start_episode(self, episode: int) -> None:
        from safeacc.metrics import EpisodeMetrics

        sc = self.settings.scenarios
        self.episode = episode
        self.scenario = sc[(self.index + episode) % len(sc)]
        if self.scenario not in self.envs:
            self.envs[self.scenario] = self.factory(self.scenario, self.settings.safety,
                                                    self.max_steps)
        self.env = self.envs[self.scenario]
        self.reset_seed = episode_seed(self.settings.seed, self.index, episode)
        self.obs, self.info = self.env.reset(seed=self.reset_seed)
        self.actions: list[np.ndarray] = []
        self.metrics = EpisodeMetrics(truck=getattr(self.env.unwrapped, "truck", None))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.actions.append(np.asarray(action, dtype=np.float32).copy())
        self.metrics.update(info, reward)
        self.obs, self.info = obs, info
        return obs, float(reward), bool(terminated), bool(truncated), info

    def state(self) -> dict[str, Any]:
        import torch

        acts = np.stack(self.actions) if self.actions else np.zeros((0, 2), np.float32)
        return {"episode": self.episode, "scenario": self.scenario,
                "reset_seed": self.reset_seed, "actions": torch.from_numpy(acts),
                "obs": torch.from_numpy(np.asarray(self.obs, np.float32).copy())}

    def restore(self, state: dict[str, Any]) -> bool:
        """Rebuild the episode in progress by replaying its actions; False if the env did not
        reproduce the saved observation (then the caller starts a fresh episode)."""
        self.start_episode(int(state["episode"]))
        if self.scenario != state["scenario"] or self.reset_seed != int(state["reset_seed"]):
            return False
        for a in state["actions"].numpy():
            _, _, terminated, truncated, _ = self.step(a)
            if terminated or truncated:
                return False
        return bool(np.array_equal(np.asarray(self.obs, np.float32), state["obs"].numpy()))


# ---------------------------------------------------------------------------- output files
def progress_until(path: Path, max_step: int) -> list[dict[str, str]]:
    """progress.csv rows with step <= max_step, without a half-written last line."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            try:
                ok = int(row["step"]) <= max_step and None not in row and row.get(
                    CSV_COLUMNS[-1]) not in (None, "")
            except (TypeError, ValueError, KeyError):
                ok = False
            if ok:
                rows.append(row)
    return rows


def progress_csv(rows: list[dict[str, str]]) -> str:
    """progress.csv text of `rows` (the columns of CSV_COLUMNS)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _truncate_progress(path: Path, max_step: int) -> int:
    """Keep progress.csv rows with step <= max_step (drops what came after the checkpoint and
    a half-written last line); returns the rows kept."""
    if not path.exists():
        return 0
    rows = progress_until(path, max_step)
    atomic_write_text(path, progress_csv(rows))
    return len(rows)


def list_checkpoints(out: Path) -> list[Path]:
    """Full checkpoints in `out`, oldest first."""
    return sorted(out.glob("checkpoint_*.pt"))


# ---------------------------------------------------------------------------- the trainer
class Trainer:
    """Owns envs, learner, replay and the run's files; `run()` trains to `settings.steps`."""

    def __init__(self, out: str | Path, settings: RunSettings, config: Any,
                 env_factory: Callable[[str, str, int], Any] | None = None,
                 resume: bool = False, show_progress: bool = True) -> None:
        import torch

        from safeacc.agents.hmpo import HMPOLearner
        from safeacc.agents.replay import SequenceReplay

        self.out, self.settings, self.config = Path(out), settings, config
        self.show_progress = show_progress
        torch.set_num_threads(config.torch_threads)
        factory = env_factory or make_env
        self.slots = [EnvSlot(i, settings, config.max_episode_steps, factory)
                      for i in range(config.num_envs)]
        for slot in self.slots:
            slot.start_episode(0)
        obs_dim = int(np.asarray(self.slots[0].obs).shape[0])
        self.learner = HMPOLearner(obs_dim, config, settings.seed)
        self.replay = SequenceReplay(config.num_envs, config.replay_capacity, obs_dim,
                                     config.retrace_steps, seed=settings.seed)
        self.env_steps = 0
        self.episodes_done = 0
        self.totals = {"violations": 0, "collisions": 0, "interventions": 0}
        self.last_episode: dict[str, Any] = {}
        self._pids: dict[tuple[int, str], Any] = {}  # PID demonstrators (warm start)
        self.stats_sum: dict[str, float] = {}
        self.stats_n = 0
        self.time_offset = 0.0
        self.start_time = time.perf_counter()
        self._console: Any = None
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress_path = self.out / "progress.csv"
        if resume and list_checkpoints(self.out):
            self._resume()
        else:
            if resume:
                self._say("[yellow]no checkpoint yet: starting the run from step 0")
            atomic_write_text(self.progress_path, ",".join(CSV_COLUMNS) + "\n")
        self._write_config()
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.out / "tb"), purge_step=self.env_steps)

    # ------------------------------------------------------------------ files
    def _write_config(self) -> None:
        from safeacc import __version__

        atomic_write_text(self.out / "config.json", json.dumps(
            {"safeacc_version": __version__, "run": self.settings.to_dict(),
             "agent": self.config.to_dict()}, indent=2) + "\n")

    def _log_episode(self, slot: EnvSlot, terminated: bool) -> None:
        s = slot.metrics.summary()
        self.episodes_done += 1
        for k in self.totals:
            self.totals[k] += int(s[k])
        row = {
            "step": self.env_steps, "episode": self.episodes_done - 1, "env": slot.index,
            "scenario": slot.scenario, "episode_steps": s["agent_steps"],
            "episode_return": f"{s['episode_return']:.6g}", "mpg": f"{s['mpg']:.6g}",
            "violations": s["violations"], "collisions": s["collisions"],
            "interventions": s["interventions"], "infeasible": s["infeasible"],
            "mean_inrange_gap_m": f"{s['mean_inrange_gap_m']:.6g}",
            "min_gap_m": f"{s['min_gap_m']:.6g}", "shifts": s["shifts"],
            "inrange_fraction": f"{s['inrange_fraction']:.4f}",
            "speed_error_out_of_range_mps": f"{s['mean_speed_error_out_of_range_mps']:.4g}",
            "terminated": int(terminated), "learner_updates": self.learner.steps,
            "total_violations": self.totals["violations"],
            "total_collisions": self.totals["collisions"],
            "wall_time_s": f"{self.wall_time():.1f}", "behaviour": slot.behaviour,
        }
        with open(self.progress_path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=CSV_COLUMNS).writerow(row)
            fh.flush()
        for k in ("episode_return", "mpg", "violations", "collisions", "interventions",
                  "mean_inrange_gap_m", "shifts"):
            v = float(s[k])
            if math.isfinite(v):
                self.writer.add_scalar(f"episode/{k}", v, self.env_steps)
        self.last_episode = {"scenario": slot.scenario, **s}
        self._print_episode(row)

    def wall_time(self) -> float:
        return self.time_offset + time.perf_counter() - self.start_time

    # ------------------------------------------------------------------ acting
    def _collect_step(self, demo: bool = False) -> None:
        """One step of every env with the behaviour policy (or, with `demo`, the PID
        baseline); rows go to the replay."""
        obs = np.stack([np.asarray(s.obs, np.float32) for s in self.slots])
        E = len(self.slots)
        if demo:
            actions = np.stack([self._pid(s).act(s.obs, s.info) for s in self.slots]
                               ).astype(np.float32)
            stored = actions[:, 0].copy()
            gear = (np.rint(actions[:, 1]) + 1).astype(np.int8)
        else:
            out = self.learner.act(obs)
            actions, stored, gear = out.env_action(), out.torque.copy(), out.gear
        rewards = np.zeros(E, np.float32)
        term = np.zeros(E, bool)
        trunc = np.zeros(E, bool)
        next_obs = np.zeros_like(obs)
        for e, slot in enumerate(self.slots):
            next_obs[e], rewards[e], term[e], trunc[e], info = slot.step(actions[e])
            safety = info.get("safety")
            if (self.config.replay_action == "applied" and safety and safety.get("intervened")
                    and "applied_action" in safety):
                stored[e] = float(safety["applied_action"])
        logmu = (np.full(E, self.learner.demo_log_prob(), np.float32) if demo
                 else out.log_prob(stored))
        self.replay.add(obs, stored, gear, logmu, rewards, term, trunc, next_obs)
        self.env_steps += E
        for e, slot in enumerate(self.slots):
            if term[e] or trunc[e]:
                self._log_episode(slot, bool(term[e]))
                slot.start_episode(slot.episode + 1)
                if demo:
                    self._pid(slot).reset(slot.obs, slot.info)

    def _pid(self, slot: EnvSlot) -> Any:
        """The PID demonstrator of the slot's current env (one per env: it keeps state)."""
        from safeacc.controllers.pid import PIDController

        key = (slot.index, slot.scenario)
        if key not in self._pids:
            self._pids[key] = PIDController(slot.env.unwrapped)  # starts reset
        return self._pids[key]

    def _warm_start(self, advance: Callable[[], None]) -> None:
        """Demonstration warm start (config demo_steps / bc_updates; not in the paper): the PID
        baseline drives every env for `demo_steps` steps under the run's safety mode, its
        steps go to the replay (they stay there as off-policy data), the actor is cloned from
        them, and the targets copy the clone. Learner episodes then start fresh."""
        c = self.config
        for slot in self.slots:
            slot.behaviour = "pid"
            self._pid(slot).reset(slot.obs, slot.info)
        for _ in range(c.demo_steps):
            self._collect_step(demo=True)
            advance()
        for slot in self.slots:  # cut the demonstrations in progress; log what they did
            self._log_episode(slot, False)
            self.replay.mark_end(slot.index)
            slot.behaviour = "hmpo"
            slot.start_episode(slot.episode + 1)
        if c.bc_updates:
            self._clone_actor()
        if c.critic_pretrain_updates:
            self._pretrain_critic()
        self.learner.sync_targets()
        self.checkpoint()

    def _clone_actor(self) -> None:
        """Behaviour cloning of the demonstrations in the replay (`HMPOLearner.clone_step`)."""
        import torch

        c = self.config
        opt = torch.optim.Adam(self.learner.actor.parameters(), lr=c.bc_lr)
        acc: dict[str, float] = {}
        n = 0
        for i in range(c.bc_updates):
            for k, v in self.learner.clone_step(self.replay.sample(c.bc_batch_size), opt).items():
                acc[k] = acc.get(k, 0.0) + v
            n += 1
            if (i + 1) % c.log_every == 0 or i + 1 == c.bc_updates:
                last = {k: v / n for k, v in acc.items()}
                for k, v in last.items():
                    self.writer.add_scalar(k, v, i + 1)
                acc, n = {}, 0
        self._say(f"behaviour cloning: {c.bc_updates} updates on "
                  f"{c.demo_steps * len(self.slots)} demonstration steps, torque rmse "
                  f"{last['bc/torque_rmse']:.4f}, gear accuracy {last['bc/gear_accuracy']:.3f}")

    def _pretrain_critic(self) -> None:
        """Regress Q(s, a) on the demonstrations' Monte-Carlo returns, on the rows whose
        return is known to within 5 % of the discounted tail (see `discounted_returns`)."""
        import torch

        c = self.config
        horizon = int(math.ceil(math.log(0.05) / math.log(c.gamma))) if c.gamma < 1 else 0
        returns, ok = self.replay.discounted_returns(c.gamma, horizon)
        rows, ok = self.replay.rows(), ok.reshape(-1)
        flat = {k: rows[k].reshape(-1, *rows[k].shape[2:])[ok]
                for k in ("obs", "torque", "gear")}
        g = returns.reshape(-1)[ok]
        opt = torch.optim.Adam(self.learner.critic.parameters(), lr=c.bc_lr)
        rng = np.random.default_rng(self.settings.seed)
        n = 16 * c.bc_batch_size
        for i in range(c.critic_pretrain_updates):
            k = rng.integers(0, g.shape[0], size=n)
            loss = self.learner.fit_critic_step(flat["obs"][k], np.clip(flat["torque"][k],
                                                -1, 1), flat["gear"][k], g[k], opt)
            if (i + 1) % c.log_every == 0:
                self.writer.add_scalar("warm_start/critic_mc_loss", loss, i + 1)
        self._say(f"critic warm start: {c.critic_pretrain_updates} regressions on the "
                  f"demonstrations' returns (mean {g.mean():.1f}), last loss {loss:.3f}")

    # ------------------------------------------------------------------ learning
    def _learn(self) -> None:
        c = self.config
        if len(self.replay) < max(c.min_replay, 1):
            return
        for _ in range(c.updates_per_iteration):
            stats = self.learner.update(self.replay.sample(c.batch_size))
            for k, v in stats.items():
                self.stats_sum[k] = self.stats_sum.get(k, 0.0) + float(v)
            self.stats_n += 1
            if self.learner.steps % c.log_every == 0:
                for k, v in self.stats_sum.items():
                    self.writer.add_scalar(k, v / self.stats_n, self.env_steps)
                self.stats_sum, self.stats_n = {}, 0

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> Path:
        from safeacc.agents.hmpo import global_rng_state, save_checkpoint

        path = self.out / f"checkpoint_{self.env_steps:09d}.pt"
        payload = {
            "config": self.config.to_dict(), "run": self.settings.to_dict(),
            "learner": self.learner.state_dict(), "replay": self.replay.state_dict(),
            "trainer": {"env_steps": self.env_steps, "episodes_done": self.episodes_done,
                        "totals": dict(self.totals), "wall_time_s": self.wall_time(),
                        "slots": [s.state() for s in self.slots]},
            "rng": global_rng_state(),
        }
        save_checkpoint(path, payload)
        save_checkpoint(self.out / "policy.pt", {
            "config": self.config.to_dict(), "run": self.settings.to_dict(),
            "learner": {"obs_dim": self.learner.obs_dim, "steps": self.learner.steps,
                        "actor": self.learner.actor.state_dict()},
            "trainer": {"env_steps": self.env_steps}})
        for old in list_checkpoints(self.out)[:-self.config.keep_checkpoints]:
            old.unlink(missing_ok=True)
        self.writer.flush()
        return path

    def _resume(self) -> None:
        from safeacc.agents.hmpo import load_checkpoint, set_global_rng_state

        data, errors = None, []
        for path in reversed(list_checkpoints(self.out)):
            try:
                data = load_checkpoint(path)
                break
            except CheckpointError as exc:
                errors.append(str(exc))
                self._say(f"[yellow]skipping unreadable checkpoint: {exc}")
        if data is None:
            raise CheckpointError("; ".join(errors) or f"no checkpoint in {self.out}")
        from safeacc.agents.hmpo import HMPOConfig

        try:  # through from_dict: a checkpoint from before a new (defaulted) field still matches
            saved = HMPOConfig.from_dict(dict(data["config"])).learning_dict()
        except ConfigError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        if saved != self.config.learning_dict():
            raise CheckpointError(f"{path}: its HMPO config differs from this run's")
        self.learner.load_state_dict(data["learner"])
        self.replay.load_state_dict(data["replay"])
        tr = data["trainer"]
        self.env_steps = int(tr["env_steps"])
        self.episodes_done = int(tr["episodes_done"])
        self.totals = {k: int(v) for k, v in tr["totals"].items()}
        self.time_offset = float(tr["wall_time_s"])
        for slot, state in zip(self.slots, tr["slots"], strict=True):
            if not slot.restore(state):
                self._say(f"[yellow]env {slot.index}: episode did not replay identically; "
                          "starting its next episode")
                self.replay.mark_end(slot.index)
                slot.start_episode(int(state["episode"]) + 1)
        set_global_rng_state(data["rng"])
        kept = _truncate_progress(self.progress_path, self.env_steps)
        self._say(f"resumed from {path.name} at step {self.env_steps} "
                  f"({self.learner.steps} updates, {kept} episodes logged)")

    # ------------------------------------------------------------------ console
    def _say(self, text: str) -> None:
        """One status line on stderr (resume notices; shown even with --no-progress)."""
        from rich.console import Console

        Console(stderr=True).print(text, soft_wrap=True)

    def _print_episode(self, row: dict[str, Any]) -> None:
        if self.show_progress and self._console is not None:
            self._console.print(
                f"step {row['step']:>8}  ep {row['episode']:>4} {row['scenario']:<14} "
                f"return {float(row['episode_return']):9.1f}  mpg {float(row['mpg']):5.2f}  "
                f"viol {row['violations']}  coll {row['collisions']}  "
                f"interv {row['interventions']}", soft_wrap=True)

    def _status(self, ups: float, sps: float) -> str:
        last = self.last_episode
        ret = f"{last['episode_return']:.1f}" if last else "-"
        mpg = f"{last['mpg']:.2f}" if last else "-"
        return (f"ret {ret}  mpg {mpg}  viol {self.totals['violations']}  "
                f"coll {self.totals['collisions']}  interv {self.totals['interventions']}  "
                f"{sps:.0f} env st/s  {ups:.1f} upd/s")

    # ------------------------------------------------------------------ main loop
    def run(self) -> dict[str, Any]:
        """Train until `settings.steps` env steps; checkpoint every `checkpoint_every`."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        c, s = self.config, self.settings
        console = Console(stderr=True)
        self._console = console if self.show_progress else None
        progress = Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TimeRemainingColumn(),
                            TextColumn("{task.fields[status]}"), console=console,
                            disable=not self.show_progress or not console.is_terminal)
        t_env = t_learn = 0.0
        n_env = n_upd = 0
        with progress:
            task = progress.add_task("train", total=s.steps, completed=self.env_steps,
                                     status="")
            if self.env_steps == 0 and c.demo_steps > 0:
                self._warm_start(lambda: progress.update(
                    task, completed=min(self.env_steps, s.steps), status="PID demonstrations"))
            next_ckpt = (self.env_steps // s.checkpoint_every + 1) * s.checkpoint_every
            while self.env_steps < s.steps:
                t0 = time.perf_counter()
                for _ in range(c.steps_per_iteration):
                    self._collect_step()
                t1 = time.perf_counter()
                u0 = self.learner.steps
                self._learn()
                t2 = time.perf_counter()
                t_env, t_learn = t_env + t1 - t0, t_learn + t2 - t1
                n_env += c.steps_per_iteration * c.num_envs
                n_upd += self.learner.steps - u0
                if self.env_steps >= next_ckpt or self.env_steps >= s.steps:
                    self.checkpoint()
                    next_ckpt = (self.env_steps // s.checkpoint_every + 1) * s.checkpoint_every
                progress.update(task, completed=min(self.env_steps, s.steps),
                                status=self._status(n_upd / max(t_learn, 1e-9),
                                                    n_env / max(t_env, 1e-9)))
        if not list_checkpoints(self.out):
            self.checkpoint()
        self.writer.close()
        return {"env_steps": self.env_steps, "learner_updates": self.learner.steps,
                "episodes": self.episodes_done, **self.totals,
                "env_steps_per_s": n_env / max(t_env, 1e-9),
                "updates_per_s": n_upd / max(t_learn, 1e-9) if n_upd else 0.0}


# ---------------------------------------------------------------------------- CLI
def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` sub-command."""
    p = subparsers.add_parser("train", help="train the hybrid MPO agent (ECBF filter, reward "
                              "shaping or neither)")
    p.add_argument("--agent", choices=("hmpo",), default="hmpo")
    p.add_argument("--safety", choices=SAFETY_MODES, default=None,
                   help="ecbf: filter + paper reward (default); reward-shaping: no filter, "
                   "-1 below z0 and -10 on collision; none: no filter, paper reward")
    p.add_argument("--scenario", metavar="A,B", default=None,
                   help="training scenario(s), alternated per episode (default: the profile's)")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="quick: minutes, for smoke checks (default); paper: the paper's setting")
    p.add_argument("--steps", type=positive_int, default=None, help="total env steps")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N",
                   help="env steps between checkpoints")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an HMPO config field (repeatable), e.g. --set batch_size=32")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in DIR from its newest checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar / episode lines")
    p.set_defaults(func=main)


def build_run(args: argparse.Namespace) -> tuple[RunSettings, Any]:
    """RunSettings and HMPOConfig from CLI args (and, with --resume, the run's config.json)."""
    from safeacc.agents.hmpo import RUNTIME_KEYS, HMPOConfig, parse_override
    from safeacc.envs import get_scenario

    out = Path(args.out)
    saved_path = out / "config.json"
    if args.resume:
        if not saved_path.is_file():
            raise ConfigError(f"--resume: {out} holds no training run (no config.json)")
        try:
            saved = json.loads(saved_path.read_text())
            run = dict(saved["run"])
            settings = RunSettings(**{**run, "scenarios": tuple(run["scenarios"])})
            config = HMPOConfig.from_dict(saved["agent"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{saved_path}: unreadable run config ({exc})") from None
        given = {"safety": args.safety, "profile": args.profile, "seed": args.seed,
                 "scenarios": tuple(args.scenario.split(",")) if args.scenario else None}
        for key, value in given.items():
            if value is not None and value != getattr(settings, key):
                raise ConfigError(f"--resume: --{key.rstrip('s')} {value} differs from the "
                                  f"run's {getattr(settings, key)}")
        if args.set:
            changed = config.replace(**dict(parse_override(t) for t in args.set))
            if changed.learning_dict() != config.learning_dict():
                raise ConfigError("--resume: --set can change only "
                                  f"{', '.join(sorted(RUNTIME_KEYS))} of an existing run")
            config = changed
        if args.steps is not None:
            settings.steps = args.steps
        if args.checkpoint_every is not None:
            settings.checkpoint_every = args.checkpoint_every
        return settings, config

    if out.exists() and (saved_path.exists() or list_checkpoints(out)):
        raise ConfigError(f"{out} already holds a training run; pass --resume to continue it "
                          "or choose another --out")
    profile_name = args.profile or "quick"
    profile = PROFILES[profile_name]
    scenarios = tuple(x.strip() for x in args.scenario.split(",")) if args.scenario else \
        tuple(profile["scenarios"])
    for name in scenarios:
        get_scenario(name)  # UnknownNameError names the known ones
    config = HMPOConfig.from_dict({**HMPOConfig().to_dict(), **profile["config"]})
    if args.set:
        config = config.replace(**dict(parse_override(t) for t in args.set))
    settings = RunSettings(
        safety=args.safety or "ecbf", scenarios=scenarios, profile=profile_name,
        steps=args.steps or profile["steps"], seed=args.seed if args.seed is not None else 0,
        checkpoint_every=args.checkpoint_every or profile["checkpoint_every"], agent=args.agent)
    return settings, config


def main(args: argparse.Namespace) -> int:
    settings, config = build_run(args)
    trainer = Trainer(args.out, settings, config, resume=args.resume,
                      show_progress=not args.no_progress)
    result = trainer.run()
    print(json.dumps(result, indent=None, default=float))
    return 0
