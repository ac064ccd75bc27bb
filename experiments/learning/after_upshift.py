"""Does a policy's gear head undo upshifts while following, and does its critic agree?

    python experiments/learning/after_upshift.py CHECKPOINT [CHECKPOINT ...]

Two views, in sensor range only (LOG.md, session 12):
1. on-policy: the target actor's p(down, hold, up) at `gear_branch.py`'s on-policy snapshot
   states where "up" is open, and one step after an upshift forced there (`after_change`);
2. replay: at the checkpoint's replay rows right after an upshift / hold / downshift (the
   previous row's gear change), where "down" is open: the actor's p, the critics' mean
   Q(down) - Q(hold) over 10 torque samples, and the E-step's gear marginal at the run's
   temperature (what the M-step fits the head to there).
Prints only; single-threaded torch, fixed seeds.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from safeacc.agents import losses as L
from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner

try:  # run as a script: experiments/learning is on sys.path
    import gear_branch as gb
except ModuleNotFoundError:  # imported as learning.after_upshift (experiments/ on sys.path)
    from learning import gear_branch as gb

SNAPSHOTS = [100, 200, 300, 400, 500, 600, 800, 1000]
ROWS = 20_000  # replay rows sampled per group
SAMPLES = 10  # torque samples per state (the E-step's)


def gear_probs(actor: torch.nn.Module, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[S, 3] masked gear-change probabilities of the actor."""
    with torch.no_grad():
        _, _, logits = actor(torch.as_tensor(obs), torch.as_tensor(mask))
    return torch.softmax(logits, -1).numpy()


def mean_p(ps: list[np.ndarray]) -> str:
    """The mean of stacked [S, 3] probabilities, printed ("-" for none)."""
    return np.array2string(np.concatenate(ps).mean(0), precision=3) if ps else "-"


def on_policy(setup: gb.Setup, rows: int) -> None:
    """p(down, hold, up) before and one step after a forced upshift, per training scenario."""
    gen = torch.Generator().manual_seed(gb.SEED)
    for name in setup.spec.scenarios:
        before, after = [], []
        for snap in gb.on_policy_snapshots(setup, name, rows, SNAPSHOTS, gen):
            post = gb.after_change(setup, name, snap, gb.UP, gen)
            sel = snap.alive & (snap.obs[:, 7] > 0.5) & snap.mask[:, gb.UP]
            sel_post = post.alive & (post.obs[:, 7] > 0.5)
            if sel.any():
                before.append(gear_probs(setup.actor, snap.obs[sel], snap.mask[sel]))
            if sel_post.any():
                after.append(gear_probs(setup.actor, post.obs[sel_post], post.mask[sel_post]))
        print(f"  on-policy {name:14s} in range, up open: p(down, hold, up) {mean_p(before)}; "
              f"one step after a forced upshift {mean_p(after)}")


def replay_rows(path: str) -> None:
    """Actor, critics and E-step at the replay's in-range rows after each gear change."""
    d = load_checkpoint(path)
    learner = HMPOLearner(int(d["learner"]["obs_dim"]), HMPOConfig.from_dict(d["agent"]))
    learner.load_state_dict(d["learner"])
    eta = learner.duals.value("temperature").detach()
    data = {k: np.asarray(v) for k, v in d["replay"]["data"].items()}
    obs, mask = data["obs"][:, 1:], data["gear_mask"][:, 1:]
    prev_gear, prev_end = data["gear"][:, :-1], data["end"][:, :-1]
    base = (obs[..., 7] > 0.5) & ~prev_end & mask[..., gb.DOWN] & mask[..., gb.HOLD]
    print(f"  replay: temperature {float(eta):.3f}")
    for label, change in (("upshift", gb.UP), ("hold", gb.HOLD), ("downshift", gb.DOWN)):
        sel = base & (prev_gear == change)
        gen = torch.Generator().manual_seed(0)
        idx = torch.randperm(int(sel.sum()), generator=gen)[:ROWS]
        o, m = torch.as_tensor(obs[sel])[idx], torch.as_tensor(mask[sel])[idx]
        with torch.no_grad():
            mean, std, logits = learner.target_actor(o, m)
            logp = torch.log_softmax(logits, -1)
            u = mean + std * torch.randn((SAMPLES, len(o)), generator=gen)
            q_t = learner.target_critic.enumerate_gears(o, u)  # [N, 3, S]
            q_o = learner.critic.enumerate_gears(o, u).mean(0)
            w = L.e_step_weights(q_t.reshape(SAMPLES * 3, -1), L.hybrid_log_prior(logp, SAMPLES),
                                 eta).reshape(SAMPLES, 3, -1).sum(0).T
        gap_t = q_t.mean(0)[gb.DOWN] - q_t.mean(0)[gb.HOLD]
        hold_better = float((gap_t <= 0).float().mean())
        print(f"  replay after {label:9s} rows {int(sel.sum()):7d}: p(down, hold, up) "
              f"{np.array2string(logp.exp().mean(0).numpy(), precision=3)}, E-step "
              f"{np.array2string(w.mean(0).numpy(), precision=3)}; Q(down) - Q(hold) target "
              f"{float(gap_t.mean()):+.3f} (hold >= down at {hold_better:.0%}), online "
              f"{float((q_o[gb.DOWN] - q_o[gb.HOLD]).mean()):+.3f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--rows-per-scenario", type=int, default=16)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    for path in a.checkpoints:
        print(path)
        on_policy(gb.load(path), a.rows_per_scenario)
        replay_rows(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
