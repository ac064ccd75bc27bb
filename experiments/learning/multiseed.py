"""Train the multi-seed runs of `safeacc reproduce --profile paper --seeds N --out DIR` in a
chosen controller order (same TrialSpecs, same run dirs, so reproduce reuses them), and keep
a copy of every policy.pt the trainers write as DIR/runs/<run>/policies/policy_<step>.pt,
for selection and the time-to-beat-PID measurement after the fact (the trainer now writes them
itself; the copy covers runs whose trainer process started before it did).

    python experiments/learning/multiseed.py /work/runs/rep16 \
        --order rl-ecbf,rl-ecbf-eco,rl-reward-shaping
"""
from __future__ import annotations

import argparse
import shutil
import threading
from pathlib import Path

import torch

from safeacc.reproduce import training_trials
from safeacc.sweep.runner import run_trials


def snapshot_loop(runs: list[Path], stop: threading.Event, period_s: float = 15.0) -> None:
    """Copy each run's policy.pt to policies/policy_<env_steps>.pt when it changes (policy.pt
    is written atomically, so a copy never sees half a file)."""
    seen: dict[Path, float] = {}
    while not stop.is_set():
        for run in runs:
            src = run / "policy.pt"
            try:
                mtime = src.stat().st_mtime
            except FileNotFoundError:
                continue
            if seen.get(run) == mtime:
                continue
            tmp = run / "policies" / ".copy.pt"
            tmp.parent.mkdir(exist_ok=True)
            shutil.copyfile(src, tmp)
            step = torch.load(tmp, weights_only=True)["trainer"]["env_steps"]
            tmp.replace(run / "policies" / f"policy_{step:09d}.pt")
            seen[run] = mtime
        stop.wait(period_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--order", default="rl-ecbf,rl-ecbf-eco,rl-reward-shaping")
    ap.add_argument("--steps", type=int, default=None,
                    help="env steps per run (default: the profile's)")
    ap.add_argument("--only-seed", type=int, default=None,
                    help="train only this seed, in this process without Ray (start one "
                         "process per seed to run more trials than cores)")
    a = ap.parse_args()
    trials = [(spec, run) for _, spec, run in training_trials(
        a.out, a.profile, a.seeds, a.steps, a.order.split(","))
        if a.only_seed is None or spec.seed == a.only_seed]
    stop = threading.Event()
    watcher = threading.Thread(target=snapshot_loop, args=([r for _, r in trials], stop),
                               daemon=True)
    watcher.start()
    try:
        for rec in run_trials(trials, evaluate=False, show_progress=False,
                              use_ray=a.only_seed is None):
            print(rec.get("dirname", ""), rec.get("error", "ok"), flush=True)
    finally:
        stop.set()
        watcher.join()


if __name__ == "__main__":
    main()
