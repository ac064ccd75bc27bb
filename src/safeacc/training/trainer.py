"""The training loop of `safeacc train`: hybrid MPO on the truck ACC envs of an `EnvSpec`.

The loop is synchronous and deterministic (same seed, same numbers): `num_envs` envs step in
lockstep (`Collector`: one batched env step and one batched filter call per physics step for
all the rows of a scenario) for `steps_per_iteration` steps with the behaviour policy, then the
learner makes `updates_per_iteration` updates on replayed 15-step sequences. The replay stores
the torque the policy proposed and its exact log-probability (SPEC 5; `replay_action="applied"`
is the older, inconsistent alternative kept for comparison). Checkpoints are taken only between
iterations and hold everything needed to continue exactly: networks, optimisers, duals, the
whole replay, every RNG and every env's state.

Output directory: config.json, progress.csv (one row per finished episode), tb/ (TensorBoard),
checkpoint_<step>.pt (full, the newest `keep_checkpoints`), policy.pt (actor only, for
`safeacc evaluate --controller rl --checkpoint DIR/policy.pt`) and policies/policy_<step>.pt
(the same at every checkpoint, all kept: ~0.5 MB each, so `safeacc select` can pick among the
whole run and learning curves can be evaluated after the fact).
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
    to_numpy,
    to_torch,
)
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner
from safeacc.agents.replay import SequenceReplay
from safeacc.console import progress_bar
from safeacc.errors import CheckpointError, ConfigError
from safeacc.io import atomic_write_json, atomic_write_text
from safeacc.training.collector import Collector, Finished
from safeacc.training.config import RUNTIME_KEYS, LoopConfig, RunSettings
from safeacc.training.envspec import EnvSpec
from safeacc.training.probes import GearProbes
from safeacc.training.progress import (
    CSV_COLUMNS,
    POLICIES_DIR,
    list_checkpoints,
    list_policies,
    policy_snapshot,
    snapshot_step,
    truncate_progress,
)
from safeacc.training.warmstart import WarmStart, demo_log_prob


def _learning(loop: Mapping[str, Any]) -> dict[str, Any]:
    """Loop settings without the RUNTIME_KEYS: what must match for a checkpoint to resume."""
    return {k: v for k, v in loop.items() if k not in RUNTIME_KEYS}


class SettingsMismatch(CheckpointError):
    """A checkpoint of another configuration: refused outright (no fallback to an older one)."""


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
        self.collector, self.learner, self.replay = self._fresh()
        self.obs_dim = self.collector.obs.shape[1]
        self.env_steps = 0
        self.episodes_done = 0
        self.totals = {"violations": 0, "collisions": 0, "interventions": 0}
        self.last_episode: dict[str, Any] = {}
        self.warm = WarmStart(self)
        self.probes = GearProbes(self.env_spec.env_kwargs(), self.agent.gear_mask)
        self.probe_visits, self.probe_rows = np.zeros(len(self.probes.names)), 0  # since last log
        self.stats_sum: dict[str, float] = {}
        self.stats_n = 0
        self.time_offset = 0.0
        self.start_time = time.perf_counter()
        self._console: Any = None
        self.out.mkdir(parents=True, exist_ok=True)
        for stale in [*self.out.glob(".*.tmp*"), *(self.out / POLICIES_DIR).glob(".*.tmp*")]:
            stale.unlink(missing_ok=True)  # a write killed half-way (kill -9)
        self.progress_path = self.out / "progress.csv"
        if resume and list_checkpoints(self.out):
            self._resume()
        else:
            if resume:
                self.say("[yellow]no checkpoint yet: starting the run from step 0")
            atomic_write_text(self.progress_path, ",".join(CSV_COLUMNS) + "\n")
        self._write_config()
        # events after the checkpoint resumed from are dropped (they are logged again); those
        # at its step were all written before it, so they stay
        self.writer = SummaryWriter(str(self.out / "tb"), purge_step=self.env_steps + 1)

    def _fresh(self) -> tuple[Collector, HMPOLearner, SequenceReplay]:
        s, c = self.settings, self.loop
        collector = Collector(self.env_spec, s.scenarios, c.num_envs, s.seed,
                              c.max_episode_steps)
        obs_dim = collector.obs.shape[1]
        learner = HMPOLearner(obs_dim, self.agent, s.seed)
        replay = SequenceReplay(c.num_envs, c.replay_capacity, obs_dim, self.agent.retrace_steps,
                                seed=s.seed)
        return collector, learner, replay

    # ------------------------------------------------------------------ files
    def record(self) -> dict[str, Any]:
        """What the run is: its settings, the agent's and the loop's, and the env block."""
        return {"safeacc_version": __version__, "run": self.settings.to_dict(),
                "agent": self.agent.to_dict(), "loop": self.loop.to_dict(),
                "env": self.env_block}

    def _write_config(self) -> None:
        atomic_write_json(self.out / "config.json", self.record(), indent=2)

    def log_episode(self, f: Finished) -> None:
        s = f.summary
        self.episodes_done += 1
        for k in self.totals:
            self.totals[k] += int(s[k])
        row = {
            "step": self.env_steps, "episode": self.episodes_done - 1, "env": f.row,
            "scenario": f.scenario, "episode_steps": s["agent_steps"],
            "episode_return": f"{s['episode_return']:.6g}", "mpg": f"{s['mpg']:.6g}",
            "violations": s["violations"], "collisions": s["collisions"],
            "interventions": s["interventions"], "infeasible": s["infeasible"],
            "mean_inrange_gap_m": f"{s['mean_inrange_gap_m']:.6g}",
            "min_gap_m": f"{s['min_gap_m']:.6g}", "shifts": s["shifts"],
            "inrange_fraction": f"{s['inrange_fraction']:.4f}",
            "speed_error_out_of_range_mps": f"{s['mean_speed_error_out_of_range_mps']:.4g}",
            "terminated": int(f.terminated), "learner_updates": self.learner.steps,
            "total_violations": self.totals["violations"],
            "total_collisions": self.totals["collisions"],
            "wall_time_s": f"{self.wall_time():.1f}", "behaviour": f.behaviour,
        }
        with open(self.progress_path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=CSV_COLUMNS).writerow(row)
            fh.flush()
        for k in ("episode_return", "mpg", "violations", "collisions", "interventions",
                  "mean_inrange_gap_m", "shifts"):
            v = float(s[k])
            if math.isfinite(v):
                self.writer.add_scalar(f"episode/{k}", v, self.env_steps)
        self.last_episode = {"scenario": f.scenario, **s}
        self._print_episode(row)

    def wall_time(self) -> float:
        return self.time_offset + time.perf_counter() - self.start_time

    # ------------------------------------------------------------------ acting
    def collect_step(self, demo: bool = False) -> None:
        """One lockstep step of every env with the behaviour policy (or, with `demo`, the PID
        baseline); the rows go to the replay."""
        col, c = self.collector, self.loop
        if demo:
            actions, stored, gear = self.warm.demo_actions()
        else:
            out = self.learner.act(col.obs, col.gear_mask)
            actions, stored, gear = out.env_action(), out.torque.copy(), out.gear
        b = col.step(actions)
        if c.replay_action == "applied":  # the filter's output with the density at it (old)
            stored = np.where(b.intervened, b.applied_action, stored).astype(np.float32)
        logmu = (np.full(col.num_envs, demo_log_prob(c), np.float32) if demo
                 else out.log_prob(stored))
        reward = b.reward
        if c.intervention_cost > 0.0:  # a learning signal only: the env's reward is unchanged
            reward = reward - c.intervention_cost * np.abs(b.applied_action - actions[:, 0])
        self.replay.add(b.obs, stored, gear, logmu, reward, b.terminated, b.truncated,
                        b.next_obs, b.gear_mask, b.next_gear_mask)
        self.probe_visits += self.probes.visits(b.obs)
        self.probe_rows += col.num_envs
        self.env_steps += col.num_envs
        for f in b.finished:
            self.log_episode(f)
            if demo:
                self.warm.pid(f.row).reset(col.obs[f.row], {})

    # ------------------------------------------------------------------ learning
    def _learn(self) -> None:
        c = self.loop
        if len(self.replay) < max(c.min_replay, 1) or c.updates_per_iteration == 0:
            return  # (no updates: the critic's one-time shift below would repeat every time)
        if (self.learner.steps == 0 and self.agent.critic_init == "mean_reward"
                and not c.critic_pretrain_updates):  # a pretrained critic has its scale
            self.learner.init_critic_value(float(self.replay.rows()["reward"].mean()))
        for _ in range(c.updates_per_iteration):
            stats = self.learner.update(self.replay.sample(self.agent.batch_size))
            for k, v in stats.items():
                self.stats_sum[k] = self.stats_sum.get(k, 0.0) + float(v)
            self.stats_n += 1
            if self.learner.steps % c.log_every == 0:
                for k, total in self.stats_sum.items():
                    self.writer.add_scalar(k, total / self.stats_n, self.env_steps)
                self.stats_sum, self.stats_n = {}, 0
                for name, p in self.probes.scalars(self.learner.actor).items():
                    self.writer.add_scalar(name, p, self.env_steps)
                share = self.probe_visits / max(self.probe_rows, 1)
                for probe, visits in zip(self.probes.names, share.tolist(), strict=True):
                    self.writer.add_scalar(f"gear/{probe}/visits", visits, self.env_steps)
                self.probe_visits[:], self.probe_rows = 0.0, 0

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> Path:
        path = self.out / f"checkpoint_{self.env_steps:09d}.pt"
        record = self.record()
        payload = {
            **record,
            "learner": self.learner.state_dict(), "replay": self.replay.state_dict(),
            "trainer": {"env_steps": self.env_steps, "episodes_done": self.episodes_done,
                        "totals": dict(self.totals), "wall_time_s": self.wall_time(),
                        "collector": to_torch(self.collector.state_dict()),
                        "log_window": {  # TensorBoard averages since the last log
                            "stats_sum": dict(self.stats_sum), "stats_n": self.stats_n,
                            "probe_visits": torch.as_tensor(self.probe_visits),
                            "probe_rows": self.probe_rows}},
            "rng": global_rng_state(),
        }
        save_checkpoint(path, payload)
        self._save_policy(record)
        for old in list_checkpoints(self.out)[:-self.loop.keep_checkpoints]:
            old.unlink(missing_ok=True)
        self.writer.flush()
        return path

    def _save_policy(self, record: dict[str, Any]) -> None:
        """policy.pt and the step's snapshot in policies/: the settings and the actor only."""
        policy = {**record,
                  "learner": {"obs_dim": self.learner.obs_dim, "steps": self.learner.steps,
                              "actor": self.learner.actor.state_dict()},
                  "trainer": {"env_steps": self.env_steps, "wall_time_s": self.wall_time()}}
        save_checkpoint(self.out / "policy.pt", policy)
        save_checkpoint(policy_snapshot(self.out, self.env_steps), policy)

    def _resume(self) -> None:
        """Continue from the newest checkpoint that loads whole; an unreadable or damaged one
        (bad shapes, a missing part, a bad RNG state) is reported and the previous one tried."""
        errors, skipped = [], []
        for path in reversed(list_checkpoints(self.out)):
            try:
                self._restore(path)
            except SettingsMismatch:
                raise
            except CheckpointError as exc:
                errors.append(str(exc))
                self.say(f"[yellow]skipping checkpoint {path.name}: {exc}")
                self.collector, self.learner, self.replay = self._fresh()
                skipped.append(path)
                continue
            per_iter = self.loop.steps_per_iteration * self.loop.num_envs
            if self.settings.steps <= self.env_steps - per_iter:  # not a rounding of the last
                raise ConfigError(f"--steps {self.settings.steps}: {self.out} has already "
                                  f"trained {self.env_steps} env steps (give at least that)")
            for bad in skipped:  # out of the listing, so pruning keeps the good ones
                bad.rename(bad.with_name(bad.name + ".unreadable"))
            kept = truncate_progress(self.progress_path, self.env_steps)
            for stale in list_policies(self.out):  # from after the checkpoint resumed from
                if snapshot_step(stale) > self.env_steps:
                    stale.unlink(missing_ok=True)
            if skipped or not policy_snapshot(self.out, self.env_steps).is_file():
                self._save_policy(self.record())  # killed in between, or policy.pt was ahead
            self.say(f"resumed from {path.name} at step {self.env_steps} "
                     f"({self.learner.steps} updates, {kept} episodes logged)")
            return
        raise CheckpointError("; ".join(errors) or f"no checkpoint in {self.out}")

    def _restore(self, path: Path) -> None:
        data = load_checkpoint(path)
        try:  # through from_dict: a checkpoint from before a new (defaulted) field matches
            theirs = {"agent": HMPOConfig.from_dict(data["agent"]).to_dict(),
                      "loop": _learning(LoopConfig.from_dict(data["loop"]).to_dict()),
                      "env": data["env"]}
        except (ConfigError, KeyError, TypeError) as exc:
            raise CheckpointError(f"unreadable run settings ({exc})") from None
        mine = {"agent": self.agent.to_dict(), "loop": _learning(self.loop.to_dict()),
                "env": self.env_block}
        for what in ("agent", "loop", "env"):
            if theirs[what] != mine[what]:
                raise SettingsMismatch(f"{path}: its {what} settings differ from this run's")
        try:
            tr = data["trainer"]
            self.learner.load_state_dict(data["learner"])
            self.replay.load_state_dict(data["replay"])
            self.collector.load_state_dict(to_numpy(tr["collector"]))
            env_steps, episodes = int(tr["env_steps"]), int(tr["episodes_done"])
            if env_steps != tr["env_steps"] or episodes != tr["episodes_done"]:
                raise ValueError("non-integer counters")
            totals = {k: int(tr["totals"][k]) for k in self.totals}
            wall = float(tr["wall_time_s"])
            window = tr.get("log_window")  # absent in checkpoints made before 2026-12-24
            if window is not None:
                stats = ({k: float(v) for k, v in window["stats_sum"].items()},
                         int(window["stats_n"]), to_numpy(window["probe_visits"]).copy(),
                         int(window["probe_rows"]))
            set_global_rng_state(data["rng"])
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise CheckpointError(f"damaged ({type(exc).__name__}: {exc})"[:200]) from None
        self.env_steps, self.episodes_done, self.totals = env_steps, episodes, totals
        self.time_offset = wall
        if window is not None:
            self.stats_sum, self.stats_n, self.probe_visits, self.probe_rows = stats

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
        """Train until `settings.steps` env steps (rounded up to whole iterations, said so);
        checkpoint every `checkpoint_every`."""
        from rich.console import Console

        c, s = self.loop, self.settings
        per_iter = c.steps_per_iteration * c.num_envs
        if s.steps > self.env_steps and s.steps % per_iter:
            self.say(f"[yellow]--steps {s.steps}: a run stops after whole iterations of "
                     f"{per_iter} env steps, so at {math.ceil(s.steps / per_iter) * per_iter}")
        console = Console(stderr=True)
        self._console = console if self.show_progress else None
        progress = progress_bar("train", console=console,
                                disable=not self.show_progress or not console.is_terminal)
        t_env = t_learn = 0.0
        n_env = n_upd = 0
        t_start = time.perf_counter()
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
                n_env += per_iter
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
        wall = time.perf_counter() - t_start
        return {"env_steps": self.env_steps, "learner_updates": self.learner.steps,
                "episodes": self.episodes_done, **self.totals,
                # env_steps_per_s is collection alone (envs, filter, acting); the training
                # throughput, learning and checkpoints included, is train_env_steps_per_s
                "env_steps_per_s": n_env / max(t_env, 1e-9),
                "updates_per_s": n_upd / max(t_learn, 1e-9) if n_upd else 0.0,
                "train_wall_s": wall, "train_env_steps_per_s": n_env / max(wall, 1e-9)}
