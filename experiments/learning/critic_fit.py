"""Can a critic layout resolve the gear (or torque) differences of a fixed policy? (issue 16,
sessions 14 and 21)

    python experiments/learning/critic_fit.py CHECKPOINT --layouts per_gear dueling \
        [--updates 20000] [--eval-every 5000] [--start warm|fresh] [--critic-lr LR]
        [--change up] [--snapshots 100 300 600] [--horizon 150] [--seed 0]
        [--truth gear|torque] [--reference 0.0]

Policy evaluation only, one mechanism: the checkpoint's target actor pi is frozen (the actor
never steps: `policy_warmup_updates` past the end), and a critic is fitted to Q^pi on the
checkpoint's own replay with the learner's Retrace targets, the run's settings but for the
critic's layout (and `--critic-lr`). `--start warm` starts every layout at the checkpoint's
trained per-gear critic, exactly (a dueling critic gets V = the mean of the three outputs and
A = the outputs: the same function), so the layouts differ only in how a gradient step moves
the three gears; `--start fresh` starts at the seed's initial critic shifted to the replay's
mean reward (`critic_init=mean_reward`).

The truth is `gear_branch.py`'s: Q^pi(s, u, change) - Q^pi(s, u, hold) by branching both
gears from the same on-policy states (fixed seeds, so every layout and evaluation sees the
same pairs, bootstrapped with the checkpoint's target critic). Printed at every evaluation:
the fitted critic's mean difference against the truth's, their correlation, and the RMSE of
the difference, in sensor range and out of it. `--truth torque` scores the torque instead:
torque_branch.py's Q^pi(s, mu(s)) - Q^pi(s, reference) (session 21: is the critic's price of
the actor's lean a bias of policy evaluation itself, with the actor frozen?). Training
scenarios only; prints only.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner
from safeacc.agents.networks import Critic
from safeacc.agents.replay import SequenceReplay

try:  # run as a script: experiments/learning is on sys.path
    import gear_branch as gb
except ModuleNotFoundError:  # imported as learning.critic_fit (experiments/ on sys.path)
    from learning import gear_branch as gb
try:
    import torque_branch as tb
except ModuleNotFoundError:
    from learning import torque_branch as tb


def from_per_gear(trained: Critic, layout: str, config: HMPOConfig) -> Critic:
    """A critic of `layout` computing exactly the function of the trained per-gear critic."""
    c = Critic(trained.obs_dim, config.hidden_sizes, config.activation, layout)
    state = {k: v.clone() for k, v in trained.state_dict().items()}
    if layout == "dueling":
        w, b = state.pop("out.weight"), state.pop("out.bias")
        state.update({"out.weight": w.mean(0, keepdim=True), "out.bias": b.mean(0, keepdim=True),
                      "adv.weight": w, "adv.bias": b})
    c.load_state_dict(state)
    return c


def learner_for(d: dict, layout: str, start: str, lr: float | None, seed: int) -> HMPOLearner:
    """The frozen-policy learner: pi = the checkpoint's target actor, the critic per `start`."""
    cfg = HMPOConfig.from_dict(d["agent"])
    trained_layout = cfg.critic
    cfg = replace(cfg, critic=layout, policy_warmup_updates=2**62,
                  critic_lr=cfg.critic_lr if lr is None else lr)
    obs_dim = int(d["learner"]["obs_dim"])
    learner = HMPOLearner(obs_dim, cfg, seed=seed)
    for name in ("actor", "target_actor"):
        getattr(learner, name).load_state_dict(d["learner"]["target_actor"])
    learner.actor.gear_uniform = learner.target_actor.gear_uniform = False
    learner.duals.load_state_dict(d["learner"]["duals"])
    learner.steps = int(d["learner"]["steps"])  # past gear_uniform_updates, as in the run
    if start == "warm":
        if trained_layout != "per_gear":
            raise SystemExit(f"--start warm needs a per_gear checkpoint, got {trained_layout}")
        trained = Critic(obs_dim, cfg.hidden_sizes, cfg.activation, "per_gear")
        trained.load_state_dict(d["learner"]["critic"])
        learner.critic.load_state_dict(from_per_gear(trained, layout, cfg).state_dict())
    learner.target_critic.load_state_dict(learner.critic.state_dict())
    return learner


def replay_of(d: dict) -> SequenceReplay:
    r = d["replay"]
    replay = SequenceReplay(int(r["num_envs"]), int(r["num_envs"]) * int(r["per_env"]),
                            int(r["obs_dim"]), int(r["seq_len"]))
    replay.load_state_dict(r)
    return replay


def score(pairs: list[gb.Pair] | list[tb.TorquePair]) -> str:
    """Fitted (q_online) against true difference, in range and out of it."""
    out = []
    for label, part in (("in range", [p for p in pairs if p.in_range]),
                        ("out of range", [p for p in pairs if not p.in_range])):
        if not part:
            continue
        q = np.array([p.q_online for p in part])
        t = np.array([p.d_boot for p in part])
        out.append(f"{label} n={len(part)} true {t.mean():+.3f} critic {q.mean():+.3f} "
                   f"corr {gb.correlation(q, t):+.2f} rmse {np.sqrt(((q - t) ** 2).mean()):.3f}")
    return " | ".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--layouts", nargs="+", default=["per_gear", "dueling"])
    p.add_argument("--updates", type=int, default=20000)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--start", choices=["warm", "fresh"], default="warm")
    p.add_argument("--critic-lr", type=float, default=None)
    p.add_argument("--change", choices=sorted(gb.CHANGES), default="up")
    p.add_argument("--snapshots", type=int, nargs="+", default=[100, 300, 600])
    p.add_argument("--rows-per-scenario", type=int, default=16)
    p.add_argument("--horizon", type=int, default=150, help="branch steps before the bootstrap")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--truth", choices=["gear", "torque"], default="gear",
                   help="score the gear change against hold, or the actor's mean torque "
                        "against --reference")
    p.add_argument("--reference", type=float, default=0.0,
                   help="the reference torque action of --truth torque")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    d = load_checkpoint(a.checkpoint)
    setup = gb.load(a.checkpoint)  # truth: the checkpoint's target actor and target critic
    replay = replay_of(d)
    for layout in a.layouts:
        learner = learner_for(d, layout, a.start, a.critic_lr, a.seed)
        if a.start == "fresh":
            learner.init_critic_value(float(replay.rows()["reward"].mean()))
        replay.rng = np.random.default_rng(a.seed)  # the same batches for every layout
        t0 = time.perf_counter()
        for k in range(a.updates + 1):
            if k % a.eval_every == 0:
                fitted = replace(setup, critic=learner.critic)
                pairs = (gb.run(fitted, a.rows_per_scenario, 4, a.horizon, a.snapshots,
                                a.change) if a.truth == "gear" else
                         tb.run(fitted, a.rows_per_scenario, a.snapshots, a.horizon,
                                a.reference))
                print(f"{layout} ({a.start}) after {k} updates "
                      f"[{time.perf_counter() - t0:.0f} s]: {score(pairs)}", flush=True)
            if k < a.updates:
                loss = float(learner.update(replay.sample(learner.config.batch_size))
                             ["loss/critic"])
                if k == a.updates - 1:
                    print(f"{layout}: last critic loss {loss:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
