"""Does the critic rank the actor's torque against a reference torque as the truth does?
(issue 16, session 20)

    python experiments/learning/torque_branch.py CHECKPOINT [...] [--reference 0.0] [--relative]
        [--rows-per-scenario 16] [--horizon 150] [--snapshots 100 300 600] [--save CSV]

gear_branch.py's method for the torque instead of the gear: at the same on-policy states of
the checkpoint's target actor, two branches start from the *same* state, one with the actor's
mean torque mu(s), one with the fixed `--reference` torque (0: the "headway" map's law, where
a residual learner starts), both with the same gear draw; then both follow the target actor for
`--horizon` steps with common random numbers and close with gamma^H V_target. Their discounted
difference is Q^pi(s, mu) - Q^pi(s, ref) up to the bootstrap's error, set against the online
and target critics' Q(s, mu, g) - Q(s, ref, g). A positive truth says the actor's lean away from
the reference pays. With `--relative` the reference is mu(s) + `--reference` in every state
(a step within the policy's own samples: the local slope the E-step acts on, where a fixed
reference far from the replay's torques asks the critic to extrapolate). A critic whose sign
disagrees, or whose difference is uncorrelated with the truth's, cannot steer the actor by
one step's torque. Training scenarios only; prints only.
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch

from safeacc.agents.hmpo import env_action
from safeacc.envs.core import V_SCALE

try:  # run as a script: experiments/learning is on sys.path
    import gear_branch as gb
except ModuleNotFoundError:  # imported as learning.torque_branch (experiments/ on sys.path)
    from learning import gear_branch as gb


@dataclass
class TorquePair:
    """One state: the actor's mean torque against the reference, by branching and by critics."""

    checkpoint: str
    scenario: str
    snapshot: int
    v: float  # host speed, m/s
    in_range: bool
    mu: float  # the actor's mean torque action
    ref: float  # the reference torque action (this state's, with --relative)
    d_boot: float  # Q^pi(s, mu) - Q^pi(s, ref): H-step return difference + bootstrap
    d_r0: float  # first-step reward difference
    q_online: float
    q_target: float


def branch(setup: gb.Setup, scenario: str, snap: gb.Snapshot, ref: float, horizon: int,
           gen: torch.Generator, relative: bool = False) -> list[TorquePair]:
    """The (mu, g) and (ref, g) branches of every live row of the snapshot."""
    src = np.flatnonzero(snap.alive)
    if not len(src):
        return []
    P = len(src)
    env = gb.branch_env(setup, scenario, snap, np.concatenate([src, src]))
    ob, mk = env.core.observe(), env.core.gear_mask()
    z, uu = torch.randn(P, generator=gen), torch.rand(P, generator=gen)
    _, g0 = gb.policy(setup.actor, ob[:P], mk[:P], z, uu)
    with torch.no_grad():
        o = torch.as_tensor(ob[:P])
        mu = setup.actor(o, torch.as_tensor(mk[:P]))[0]
        r_t = (mu + ref).clamp(-1.0, 1.0) if relative else torch.full_like(mu, ref)
        gi = torch.as_tensor(g0)[:, None]
        q_on = (setup.critic.all_gears(o, mu).gather(1, gi)
                - setup.critic.all_gears(o, r_t).gather(1, gi))[:, 0].numpy()
        q_tg = (setup.target_critic.all_gears(o, mu).gather(1, gi)
                - setup.target_critic.all_gears(o, r_t).gather(1, gi))[:, 0].numpy()
    act = env_action(np.concatenate([mu.numpy(), r_t.numpy()]),
                     np.concatenate([g0, g0]))
    ret, r_first, _, boot = gb.follow(setup, env, act, horizon, gen)
    ret = ret + boot
    o0 = snap.obs[src]
    return [TorquePair(setup.path, scenario, snap.step, float(o0[p, 0] * V_SCALE),
                       bool(o0[p, 7] > 0.5), float(mu[p]), float(r_t[p]) if relative else ref,
                       float(ret[p] - ret[P + p]),
                       float(r_first[p] - r_first[P + p]), float(q_on[p]), float(q_tg[p]))
            for p in range(P)]


def run(setup: gb.Setup, rows: int, snapshots: list[int], horizon: int, ref: float,
        relative: bool = False) -> list[TorquePair]:
    """Every training scenario's pairs at the given agent steps (fixed seeds: the same states
    for any critic put into `setup`)."""
    gen = torch.Generator().manual_seed(gb.SEED)
    pairs: list[TorquePair] = []
    for name in setup.spec.scenarios:
        for snap in gb.on_policy_snapshots(setup, name, rows, snapshots, gen):
            pairs += branch(setup, name, snap, ref, horizon, gen, relative)
    return pairs


def summary(label: str, pairs: list[TorquePair]) -> str:
    """One line: the truth (mean, standard error) against both critics."""
    col = {f.name: np.array([getattr(p, f.name) for p in pairs]) for f in fields(TorquePair)}
    true = col["d_boot"]
    se = true.std() / np.sqrt(len(true))
    agree = np.mean(np.sign(col["q_online"]) == np.sign(true))
    return (f"  {label:24s} n={len(pairs):4d}  mu - ref {np.mean(col['mu'] - col['ref']):+.3f}  "
            f"true dQ {true.mean():+.3f} ±{se:.3f} (>0 in {np.mean(true > 0):.2f})  "
            f"first-step dr {col['d_r0'].mean():+.4f}  critic online {col['q_online'].mean():+.3f}"
            f"  target {col['q_target'].mean():+.3f}  sign agrees {agree:.2f}  corr(online, "
            f"true) {gb.correlation(col['q_online'], true):+.2f}  corr(target, true) "
            f"{gb.correlation(col['q_target'], true):+.2f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--reference", type=float, default=0.0, help="the reference torque action")
    p.add_argument("--relative", action="store_true",
                   help="the reference is mu(s) + --reference in every state")
    p.add_argument("--rows-per-scenario", type=int, default=16)
    p.add_argument("--horizon", type=int, default=150)
    p.add_argument("--snapshots", type=int, nargs="+", default=[100, 300, 600], metavar="STEP")
    p.add_argument("--save", default=None, metavar="PATH", help="write every pair as CSV")
    a = p.parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    everything: list[TorquePair] = []
    try:
        for path in a.checkpoints:
            t0 = time.perf_counter()
            setup = gb.load(path)
            pairs = run(setup, a.rows_per_scenario, a.snapshots, a.horizon, a.reference,
                        a.relative)
            where = "mu(s) + " if a.relative else ""
            print(f"{path}: {len(pairs)} states, H={a.horizon}, reference {where}"
                  f"{a.reference:+.2f}, {time.perf_counter() - t0:.0f} s")
            print(summary("all", pairs))
            for name in setup.spec.scenarios:
                for inr in (False, True):
                    part = [q for q in pairs if q.scenario == name and q.in_range == inr]
                    if part:
                        print(summary(f"{name} in_range={inr}", part))
            everything += pairs
    finally:
        torch.set_num_threads(threads)
    if a.save:
        with open(a.save, "w", newline="") as fh:
            w = csv.DictWriter(fh, [f.name for f in fields(TorquePair)])
            w.writeheader()
            w.writerows(asdict(q) for q in everything)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
