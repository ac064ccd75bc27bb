"""Can a critic layout resolve the gear (or torque) differences of a fixed policy? (issue 16,
sessions 14 and 21)

    python experiments/learning/critic_fit.py CHECKPOINT --layouts per_gear dueling \
        [--updates 20000] [--eval-every 5000] [--start warm|fresh] [--critic-lr LR]
        [--change up] [--snapshots 100 300 600] [--horizon 150] [--seed 0]
        [--truth gear|torque] [--reference 0.0 ...] [--relative]
        [--targets retrace|mc] [--mc-horizon 300] [--recent 1.0] [--collect 0]
        [--uniform-prob 0.0]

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
the actor's lean a bias of policy evaluation itself, with the actor frozen?), with
`--relative` the local slope mu(s) + reference, one line part per reference.

`--targets mc` (session 22) regresses Q(s, u, g) on each replayed row's discounted return
instead of the Retrace targets (rows at least `--mc-horizon` steps before a cut, or whose
episode terminated), so nothing is bootstrapped; `--recent F` keeps the newest fraction F of
every env's rows, whose behaviour is close to the frozen pi (MC estimates Q of the behaviour
that logged the rows, and the replay's older rows come from a drifting actor); `--collect N`
fits on N fresh env steps of the frozen pi itself (its std and gear draws) instead of the
checkpoint's replay: on-policy rows, for which MC and Retrace estimate the same Q^pi;
`--uniform-prob P` collects them with that share of U(-1, 1) torque steps
(`HMPOConfig.uniform_torque_prob`, stored with the mixture's density: off-policy rows that
Retrace corrects, with a torque contrast far wider than the std).
Training scenarios only; prints only.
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
from safeacc.training.collector import Collector
from safeacc.training.warmstart import fit_critic_step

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


def collect(setup: gb.Setup, learner: HMPOLearner, steps: int, num_envs: int, seq_len: int,
            seed: int) -> SequenceReplay:
    """`steps` env steps (rounded up to whole lockstep steps) of the learner's behaviour policy
    on the checkpoint's training scenarios, stored as training stores them (the proposed
    torque and its exact log-probability)."""
    col = Collector(setup.spec, tuple(setup.spec.scenarios), num_envs, seed)
    per_env = -(-steps // num_envs)
    replay = SequenceReplay(num_envs, num_envs * per_env, col.obs.shape[1], seq_len, seed)
    for _ in range(per_env):
        out = learner.act(col.obs, col.gear_mask)
        b = col.step(out.env_action())
        replay.add(b.obs, out.torque, out.gear, out.log_prob(out.torque), b.reward,
                   b.terminated, b.truncated, b.next_obs, b.gear_mask, b.next_gear_mask)
    return replay


def recent(replay: SequenceReplay, frac: float) -> SequenceReplay:
    """The newest fraction `frac` of every env's rows, as a replay of its own."""
    if not 0.0 < frac <= 1.0:
        raise SystemExit(f"--recent must be in (0, 1], got {frac}")
    n = min(replay.size, max(replay.seq_len + 1, int(round(replay.size * frac))))
    if n == replay.size:
        return replay
    state = replay.state_dict()
    state.update(per_env=n, size=n, data={k: v[:, -n:] for k, v in state["data"].items()})
    out = SequenceReplay(replay.num_envs, replay.num_envs * n, replay.obs_dim, replay.seq_len)
    out.load_state_dict(state)
    return out


def mc_rows(replay: SequenceReplay, gamma: float, horizon: int) -> dict[str, np.ndarray]:
    """The rows a Monte-Carlo target is known for: obs, torque, gear and their return."""
    rows = replay.returns_rows(gamma, horizon)
    if not len(rows["ret"]):
        raise SystemExit(f"no replayed row lies {horizon} steps before a cut: lower "
                         "--mc-horizon")
    return rows


def mc_update(learner: HMPOLearner, rows: dict[str, np.ndarray], idx: np.ndarray) -> float:
    """One critic step regressing Q(s, u, g) on the rows' returns (in the critic's unit)."""
    return fit_critic_step(learner, rows["obs"][idx], rows["torque"][idx], rows["gear"][idx],
                           rows["ret"][idx] * learner.config.reward_scale, learner.critic_opt)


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
    p.add_argument("--reference", type=float, nargs="+", default=[0.0],
                   help="the reference torque action(s) of --truth torque")
    p.add_argument("--relative", action="store_true",
                   help="--truth torque: the reference is mu(s) + --reference")
    p.add_argument("--targets", choices=["retrace", "mc"], default="retrace",
                   help="the critic's regression targets")
    p.add_argument("--mc-horizon", type=int, default=300,
                   help="--targets mc: steps a row needs before a cut")
    p.add_argument("--recent", type=float, default=1.0,
                   help="fit on the newest fraction of the replay only")
    p.add_argument("--collect", type=int, default=0,
                   help="fit on this many fresh env steps of the frozen pi (0: the replay)")
    p.add_argument("--uniform-prob", type=float, default=0.0,
                   help="--collect: the share of uniform torque steps in the behaviour")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    d = load_checkpoint(a.checkpoint)
    setup = gb.load(a.checkpoint)  # truth: the checkpoint's target actor and target critic
    cfg = HMPOConfig.from_dict(d["agent"])
    if a.collect:
        t0 = time.perf_counter()
        pi = learner_for(d, a.layouts[0], a.start, a.critic_lr, a.seed)  # acts as pi
        pi.config = replace(pi.config, uniform_torque_prob=a.uniform_prob)
        replay = collect(setup, pi, a.collect, int(d["replay"]["num_envs"]), cfg.retrace_steps,
                         a.seed)
        print(f"collected {len(replay)} rows of the frozen pi in {time.perf_counter() - t0:.0f} s",
              flush=True)
    else:
        replay = recent(replay_of(d), a.recent)
    mc = mc_rows(replay, cfg.gamma, a.mc_horizon) if a.targets == "mc" else None
    if mc is not None:
        print(f"MC targets: {len(mc['ret'])} of {len(replay)} rows, mean return "
              f"{float(mc['ret'].mean()):.2f}", flush=True)
    for layout in a.layouts:
        learner = learner_for(d, layout, a.start, a.critic_lr, a.seed)
        if a.start == "fresh":
            learner.init_critic_value(float(replay.rows()["reward"].mean()))
        replay.rng = np.random.default_rng(a.seed)  # the same batches for every layout
        t0 = time.perf_counter()
        for k in range(a.updates + 1):
            if k % a.eval_every == 0:
                fitted = replace(setup, critic=learner.critic)
                if a.truth == "gear":
                    line = score(gb.run(fitted, a.rows_per_scenario, 4, a.horizon,
                                        a.snapshots, a.change))
                else:
                    parts = [score(tb.run(fitted, a.rows_per_scenario, a.snapshots, a.horizon,
                                          ref, a.relative)) for ref in a.reference]
                    line = (parts[0] if len(parts) == 1 else " || ".join(
                        f"ref {ref:+.2f}: {s}" for ref, s in zip(a.reference, parts,
                                                                 strict=True)))
                print(f"{layout} ({a.start}) after {k} updates "
                      f"[{time.perf_counter() - t0:.0f} s]: {line}", flush=True)
            if k < a.updates:
                if mc is not None:  # as many transitions as a Retrace batch
                    idx = replay.rng.integers(0, len(mc["ret"]), cfg.batch_size * cfg.retrace_steps)
                    loss = mc_update(learner, mc, idx)
                else:
                    loss = float(learner.update(replay.sample(cfg.batch_size))["loss/critic"])
                if k == a.updates - 1:
                    print(f"{layout}: last critic loss {loss:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
