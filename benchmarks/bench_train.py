"""Training throughput of hybrid MPO (not a test).

Prints one table: learner updates/s for the paper config (3x256 actor and critic, 16
sequences x 15 steps, 20 torque samples x 3 gears per state) with 1 and 2 torch threads, and
env steps/s of the collection phase (acting + env + replay) with the ECBF filter and without.
Then profiles one learner update with cProfile and prints the top entries.

    .venv/bin/python benchmarks/bench_train.py [--seconds S] [--no-profile]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import platform
import pstats
import time

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from safeacc.agents import HMPOConfig, HMPOLearner, SequenceReplay
from safeacc.training import LoopConfig, RunSettings, Trainer

NUM_ENVS = LoopConfig().num_envs


def _filled(config: HMPOConfig, steps: int = 2_000) -> tuple[HMPOLearner, SequenceReplay]:
    """A learner and a replay filled with synthetic rows of the right shapes."""
    rng = np.random.default_rng(0)
    learner = HMPOLearner(8, config, seed=0)
    replay = SequenceReplay(NUM_ENVS, 100_000, 8, config.retrace_steps, seed=0)
    obs = rng.uniform(-1, 1, (NUM_ENVS, 8)).astype(np.float32)
    for _ in range(steps):
        out = learner.act(obs)
        nxt = np.clip(obs + 0.05 * rng.normal(size=obs.shape), -2, 2).astype(np.float32)
        replay.add(obs, out.torque, out.gear, out.log_prob(out.torque),
                   rng.uniform(0, 1, NUM_ENVS), rng.random(NUM_ENVS) < 1e-3,
                   rng.random(NUM_ENVS) < 1e-3, nxt)
        obs = nxt
    return learner, replay


def updates_per_s(config: HMPOConfig, threads: int, seconds: float) -> float:
    torch.set_num_threads(threads)
    learner, replay = _filled(config)
    for _ in range(20):  # warm up
        learner.update(replay.sample(config.batch_size))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        learner.update(replay.sample(config.batch_size))
        n += 1
    return n / (time.perf_counter() - t0)


def env_steps_per_s(safety: str, seconds: float, out: str) -> float:
    """Collection phase only (updates off): acting, env stepping, replay insertion."""
    loop = LoopConfig(updates_per_iteration=0, torch_threads=1)
    settings = RunSettings(safety=safety, steps=10**9, checkpoint_every=10**9)
    trainer = Trainer(out, settings, HMPOConfig(), loop, show_progress=False)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        trainer.collect_step()
        n += loop.num_envs
    trainer.writer.close()
    return n / (time.perf_counter() - t0)


def profile_update(config: HMPOConfig, threads: int) -> str:
    torch.set_num_threads(threads)
    learner, replay = _filled(config)
    for _ in range(5):
        learner.update(replay.sample(config.batch_size))
    batch = replay.sample(config.batch_size)
    prof = cProfile.Profile()
    prof.enable()
    learner.update(batch)
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(14)
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="per measurement")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args()
    import tempfile

    config = HMPOConfig()
    table = Table(title=f"hybrid MPO training throughput ({platform.processor() or 'cpu'}, "
                  f"{os.cpu_count()} cores, torch {torch.__version__})")
    table.add_column("what")
    table.add_column("setting")
    table.add_column("rate", justify="right")
    for threads in (1, 2):
        r = updates_per_s(config, threads, args.seconds)
        table.add_row("learner updates/s", f"{threads} torch thread(s)", f"{r:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        for safety in ("ecbf", "none"):
            r = env_steps_per_s(safety, args.seconds, os.path.join(tmp, safety))
            table.add_row("env steps/s (collect)", f"{NUM_ENVS} envs, safety {safety}",
                          f"{r:.0f}")
    Console().print(table)
    c, lp = config, LoopConfig()
    per_iter = lp.num_envs * lp.steps_per_iteration
    print(f"paper profile: {lp.updates_per_iteration} updates per {per_iter} env steps, "
          f"{c.batch_size}x{c.retrace_steps} transitions per update -> each transition is "
          f"replayed ~{lp.updates_per_iteration * c.batch_size * c.retrace_steps / per_iter:.0f}"
          " times")
    if not args.no_profile:
        print("\ncProfile of one learner update (2 threads):")
        print(profile_update(config, 2))


if __name__ == "__main__":
    main()
