"""The training loop of `safeacc train`: hybrid MPO on the truck ACC envs of an `EnvSpec`.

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

import csv
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter

from safeacc import __version__
from safeacc.agents.checkpoint import (
    global_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_global_rng_state,
)
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner
from safeacc.agents.replay import SequenceReplay
from safeacc.console import progress_bar
from safeacc.errors import CheckpointError, ConfigError
from safeacc.io import atomic_write_json, atomic_write_text
from safeacc.metrics import EpisodeMetrics
from safeacc.training.config import RUNTIME_KEYS, LoopConfig, RunSettings
from safeacc.training.envspec import EnvSpec
from safeacc.training.progress import CSV_COLUMNS, truncate_progress
from safeacc.training.warmstart import WarmStart, demo_log_prob


def list_checkpoints(out: Path) -> list[Path]:
    """Full checkpoints in `out`, oldest first."""
    return sorted(out.glob("checkpoint_*.pt"))


def _learning(loop: Mapping[str, Any]) -> dict[str, Any]:
    """Loop settings without the RUNTIME_KEYS: what must match for a checkpoint to resume."""
    return {k: v for k, v in loop.items() if k not in RUNTIME_KEYS}


def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """Reset seed of an env's k-th episode (independent streams, reproducible on resume)."""
    return int(np.random.SeedSequence([seed, env_index, episode]).generate_state(1)[0])


class EnvSlot:
    """One of the lockstep envs: its current episode, the actions sent and running stats."""

    def __init__(self, index: int, settings: RunSettings, max_episode_steps: int,
                 env_spec: EnvSpec) -> None:
        self.index, self.settings, self.max_steps = index, settings, max_episode_steps
        self.env_spec = env_spec
        self.envs: dict[str, Any] = {}
        self.episode = -1  # incremented by start_episode
        self.behaviour = "hmpo"  # "pid" while the slot drives demonstrations

    def start_episode(self, episode: int) -> None:
        sc = self.settings.scenarios
        self.episode = episode
        self.scenario = sc[(self.index + episode) % len(sc)]
        if self.scenario not in self.envs:
            self.envs[self.scenario] = self.env_spec.make(self.scenario, self.max_steps)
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




class Trainer:
    """Owns envs, learner, replay and the run's files; `run()` trains to `settings.steps`."""

    def __init__(self, out: str | Path, settings: RunSettings, agent: HMPOConfig,
                 loop: LoopConfig, env: EnvSpec | None = None, resume: bool = False,
                 show_progress: bool = True) -> None:
        self.out, self.settings = Path(out), settings
        self.agent, self.loop = agent, loop
        self.env_spec = env or EnvSpec.for_run(settings.safety, settings.scenarios)
        missing = [s for s in settings.scenarios if s not in self.env_spec.scenarios]
        if missing:
            raise ConfigError(f"the env spec has no scenario {', '.join(missing)}")
        loop.check_against(agent)
        self.env_block = self.env_spec.block()
        self.show_progress = show_progress
        torch.set_num_threads(loop.torch_threads)
        self.slots = [EnvSlot(i, settings, loop.max_episode_steps, self.env_spec)
                      for i in range(loop.num_envs)]
        for slot in self.slots:
            slot.start_episode(0)
        obs_dim = int(np.asarray(self.slots[0].obs).shape[0])
        self.learner = HMPOLearner(obs_dim, agent, settings.seed)
        self.replay = SequenceReplay(loop.num_envs, loop.replay_capacity, obs_dim,
                                     agent.retrace_steps, seed=settings.seed)
        self.env_steps = 0
        self.episodes_done = 0
        self.totals = {"violations": 0, "collisions": 0, "interventions": 0}
        self.last_episode: dict[str, Any] = {}
        self.warm = WarmStart(self)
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
                self.say("[yellow]no checkpoint yet: starting the run from step 0")
            atomic_write_text(self.progress_path, ",".join(CSV_COLUMNS) + "\n")
        self._write_config()
        self.writer = SummaryWriter(str(self.out / "tb"), purge_step=self.env_steps)

    # ------------------------------------------------------------------ files
    def record(self) -> dict[str, Any]:
        """What the run is: its settings, the agent's and the loop's, and the env block."""
        return {"safeacc_version": __version__, "run": self.settings.to_dict(),
                "agent": self.agent.to_dict(), "loop": self.loop.to_dict(),
                "env": self.env_block}

    def _write_config(self) -> None:
        atomic_write_json(self.out / "config.json", self.record(), indent=2)

    def log_episode(self, slot: EnvSlot, terminated: bool) -> None:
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
    def collect_step(self, demo: bool = False) -> None:
        """One step of every env with the behaviour policy (or, with `demo`, the PID
        baseline); rows go to the replay."""
        obs = np.stack([np.asarray(s.obs, np.float32) for s in self.slots])
        E = len(self.slots)
        if demo:
            actions, stored, gear = self.warm.demo_actions()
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
            if (self.loop.replay_action == "applied" and safety and safety.get("intervened")
                    and "applied_action" in safety):
                stored[e] = float(safety["applied_action"])
        logmu = (np.full(E, demo_log_prob(self.loop), np.float32) if demo
                 else out.log_prob(stored))
        self.replay.add(obs, stored, gear, logmu, rewards, term, trunc, next_obs)
        self.env_steps += E
        for e, slot in enumerate(self.slots):
            if term[e] or trunc[e]:
                self.log_episode(slot, bool(term[e]))
                slot.start_episode(slot.episode + 1)
                if demo:
                    self.warm.pid(slot).reset(slot.obs, slot.info)

    # ------------------------------------------------------------------ learning
    def _learn(self) -> None:
        c = self.loop
        if len(self.replay) < max(c.min_replay, 1):
            return
        for _ in range(c.updates_per_iteration):
            stats = self.learner.update(self.replay.sample(self.agent.batch_size))
            for k, v in stats.items():
                self.stats_sum[k] = self.stats_sum.get(k, 0.0) + float(v)
            self.stats_n += 1
            if self.learner.steps % c.log_every == 0:
                for k, total in self.stats_sum.items():
                    self.writer.add_scalar(k, total / self.stats_n, self.env_steps)
                self.stats_sum, self.stats_n = {}, 0

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> Path:
        path = self.out / f"checkpoint_{self.env_steps:09d}.pt"
        record = self.record()
        payload = {
            **record,
            "learner": self.learner.state_dict(), "replay": self.replay.state_dict(),
            "trainer": {"env_steps": self.env_steps, "episodes_done": self.episodes_done,
                        "totals": dict(self.totals), "wall_time_s": self.wall_time(),
                        "slots": [s.state() for s in self.slots]},
            "rng": global_rng_state(),
        }
        save_checkpoint(path, payload)
        save_checkpoint(self.out / "policy.pt", {
            **record,
            "learner": {"obs_dim": self.learner.obs_dim, "steps": self.learner.steps,
                        "actor": self.learner.actor.state_dict()},
            "trainer": {"env_steps": self.env_steps}})
        for old in list_checkpoints(self.out)[:-self.loop.keep_checkpoints]:
            old.unlink(missing_ok=True)
        self.writer.flush()
        return path

    def _resume(self) -> None:
        data, errors = None, []
        for path in reversed(list_checkpoints(self.out)):
            try:
                data = load_checkpoint(path)
                break
            except CheckpointError as exc:
                errors.append(str(exc))
                self.say(f"[yellow]skipping unreadable checkpoint: {exc}")
        if data is None:
            raise CheckpointError("; ".join(errors) or f"no checkpoint in {self.out}")
        try:  # through from_dict: a checkpoint from before a new (defaulted) field matches
            theirs = {"agent": HMPOConfig.from_dict(data["agent"]).to_dict(),
                      "loop": _learning(LoopConfig.from_dict(data["loop"]).to_dict()),
                      "env": data["env"]}
        except (ConfigError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: unreadable run settings ({exc})") from None
        mine = {"agent": self.agent.to_dict(), "loop": _learning(self.loop.to_dict()),
                "env": self.env_block}
        for what in ("agent", "loop", "env"):
            if theirs[what] != mine[what]:
                raise CheckpointError(f"{path}: its {what} settings differ from this run's")
        self.learner.load_state_dict(data["learner"])
        self.replay.load_state_dict(data["replay"])
        tr = data["trainer"]
        self.env_steps = int(tr["env_steps"])
        self.episodes_done = int(tr["episodes_done"])
        self.totals = {k: int(v) for k, v in tr["totals"].items()}
        self.time_offset = float(tr["wall_time_s"])
        for slot, state in zip(self.slots, tr["slots"], strict=True):
            if not slot.restore(state):
                self.say(f"[yellow]env {slot.index}: episode did not replay identically; "
                          "starting its next episode")
                self.replay.mark_end(slot.index)
                slot.start_episode(int(state["episode"]) + 1)
        set_global_rng_state(data["rng"])
        kept = truncate_progress(self.progress_path, self.env_steps)
        self.say(f"resumed from {path.name} at step {self.env_steps} "
                  f"({self.learner.steps} updates, {kept} episodes logged)")

    # ------------------------------------------------------------------ console
    def say(self, text: str) -> None:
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
        c, s = self.loop, self.settings
        console = Console(stderr=True)
        self._console = console if self.show_progress else None
        progress = progress_bar("train", console=console,
                                disable=not self.show_progress or not console.is_terminal)
        t_env = t_learn = 0.0
        n_env = n_upd = 0
        with progress:
            task = progress.add_task("train", total=s.steps, completed=self.env_steps,
                                     status="")
            if self.env_steps == 0 and c.demo_steps > 0:
                self.warm.run(lambda: progress.update(
                    task, completed=min(self.env_steps, s.steps), status="PID demonstrations"))
            next_ckpt = (self.env_steps // s.checkpoint_every + 1) * s.checkpoint_every
            while self.env_steps < s.steps:
                t0 = time.perf_counter()
                for _ in range(c.steps_per_iteration):
                    self.collect_step()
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
