"""Exact, state-matched check of the critic's Q(s, u, down) - Q(s, u, hold) (issue 16).

    python experiments/learning/gear_branch.py CHECKPOINT [...] [--rows-per-scenario 16]
        [--samples 4] [--horizon 150] [--snapshots 100 300 600] [--change down|up]
        [--init-seed SEED] [--save CSV]

States are drawn on-policy: every training scenario of the checkpoint is run from reset in
`--rows-per-scenario` rows with the checkpoint's target actor (stochastic, masked gears), and
the vectorised env is snapshotted whole (lead trace, time, previous engine torque, the rows'
RNGs) at the `--snapshots` steps. At every live snapshot row where "down" is allowed, for
`--samples` torque samples u ~ pi(.|s), two branches start from the *same* state: (u, down) and
(u, hold) (with `--change up`: (u, up) and (u, hold), at the rows where "up" is allowed). Both
then follow the target actor for `--horizon` steps with common random numbers (the same
Gaussian noise, the same uniform for the gear draw, the same env RNG), and a
bootstrap gamma^H V_target(s_H) closes the return (V_target: the target actor's gears over 10
torque samples of the target critic). The discounted difference of the two returns is
Q^pi(s, u, down) - Q^pi(s, u, hold) of the target policy up to the bootstrap's error; it is set
against the online and the target critic at the same (s, u): mean, standard error of the truth,
and the per-(s, u) correlation, for all pairs, per scenario and in / out of sensor range.
Returns and rewards are in the critic's unit (env reward x the run's reward_scale).

Unlike gear_mc.py this compares the two gears at the same states and under the policy the
critic evaluates (Retrace with pi_target), so its sign and size are evidence about the critic.
`--init-seed SEED` replaces the checkpoint's networks by the initial ones of a run with that
seed (the environments stay the checkpoint's). Prints only; `--save PATH` writes every pair as
CSV. Single-threaded torch; the random numbers are fixed (seed 123), so a rerun is exact.
`--after-change up` takes the states one step after an upshift forced at the on-policy states
(does pi undo an upshift there, and should it?); "apart" and "rejoin" say how long the two
branches' gears differ and how they meet again (the change undone, or hold following it).
"""

from __future__ import annotations

import argparse
import copy
import csv
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner, env_action
from safeacc.agents.networks import Actor, Critic
from safeacc.envs.core import V_SCALE
from safeacc.envs.vector import TruckACCVecEnv
from safeacc.training.envspec import EnvSpec

SEED = 123  # the torch generator of every noise draw
RESET_SEED = 90_000  # env seeds of the on-policy rows: RESET_SEED + row
V_SAMPLES = 10  # torque samples of the bootstrap value
DOWN, HOLD, UP = 0, 1, 2  # gear-change indices of the actor and the critic
CHANGES = {"down": DOWN, "up": UP}


@dataclass
class Pair:
    """One (s, u): where it is, and Q(down) - Q(hold) by branching and by the critics."""

    checkpoint: str
    scenario: str
    snapshot: int  # agent step of the on-policy run
    v: float  # host speed, m/s
    gear: int
    in_range: bool
    u: float  # the shared first torque
    d_ret: float  # H-step discounted return difference (change - hold), no bootstrap
    d_boot: float  # ... plus the bootstrap: the true difference
    d_r0: float  # first-step reward difference (x reward_scale, like all returns here)
    q_online: float
    q_target: float
    both_live: bool  # neither branch ended within H steps
    apart: int  # steps of the H at which the two branches drive different gears
    rejoin: str  # how the gears first met again: "undone" (the change branch shifted back to
    # the start gear), "followed" (hold reached the changed gear), "other", or "never"


@dataclass
class Snapshot:
    """The vectorised env at one step of the on-policy run, with its observation and mask."""

    step: int
    state: dict[str, Any]
    obs: np.ndarray
    mask: np.ndarray
    alive: np.ndarray


@dataclass
class Setup:
    """What a checkpoint provides: its env spec, gamma, and the networks to check."""

    path: str
    spec: EnvSpec
    gamma: float
    reward_scale: float  # the critic's unit: env reward x reward_scale
    actor: Actor  # the target actor: the policy pi whose Q the critic estimates
    critic: Critic
    target_critic: Critic


def load(path: str, init_seed: int | None = None) -> Setup:
    """The checkpoint's spec and networks (the run's initial networks if init_seed is given)."""
    d = load_checkpoint(path)
    cfg = HMPOConfig.from_dict(d["agent"])
    learner = HMPOLearner(int(d["learner"]["obs_dim"]), cfg,
                          seed=0 if init_seed is None else init_seed)
    if init_seed is None:
        learner.load_state_dict(d["learner"])
    learner.target_actor.gear_uniform = False
    return Setup(path, EnvSpec.from_block(d["env"]), cfg.gamma, cfg.reward_scale,
                 learner.target_actor, learner.critic, learner.target_critic)


def policy(actor: Actor, obs: np.ndarray, mask: np.ndarray, z: torch.Tensor,
           uu: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Torque and gear index of the actor from given N(0, 1) noise z and uniforms uu (CRN)."""
    with torch.no_grad():
        mean, std, logits = actor(torch.as_tensor(obs), torch.as_tensor(mask))
        u = mean + std * z
        p = torch.softmax(logits, -1)
        g = (uu[:, None] > torch.cumsum(p, -1)[:, :2]).sum(-1)  # inverse CDF
        g = torch.minimum(g, torch.tensor(2))
        allowed = torch.as_tensor(mask).gather(1, g[:, None])[:, 0]
        g = torch.where(allowed, g, torch.ones_like(g))  # never a masked gear by rounding
    return u.numpy(), g.numpy()


def v_target(setup: Setup, obs: np.ndarray, mask: np.ndarray,
             gen: torch.Generator) -> np.ndarray:
    """V(s) = sum_g pi(g|s) mean_n Q_target(s, u_n, g), u_n ~ pi(.|s)."""
    with torch.no_grad():
        o = torch.as_tensor(obs)
        mean, std, logits = setup.actor(o, torch.as_tensor(mask))
        u = mean + std * torch.randn((V_SAMPLES, o.shape[0]), generator=gen)
        q = setup.target_critic.enumerate_gears(o, u)  # [N, 3, S]
        return (q.mean(0) * torch.softmax(logits, -1).T).sum(0).numpy()


def make_env(setup: Setup, scenario: str, n: int) -> TruckACCVecEnv:
    """n rows of the scenario with the run's env settings, no autoreset, no time limit."""
    return TruckACCVecEnv(n, setup.spec.scenario(scenario),
                          autoreset_mode=AutoresetMode.DISABLED, **setup.spec.env_kwargs())


def on_policy_snapshots(setup: Setup, scenario: str, rows: int, steps: list[int],
                        gen: torch.Generator) -> list[Snapshot]:
    """Run the target actor from reset and snapshot the env at the given steps."""
    vec = make_env(setup, scenario, rows)
    obs, info = vec.reset(seed=[RESET_SEED + i for i in range(rows)])
    mask = info["gear_mask"]
    alive = np.ones(rows, bool)
    snaps = []
    for k in range(max(steps) + 1):
        if k in steps:
            snaps.append(Snapshot(k, copy.deepcopy(vec.state_dict()), obs.copy(), mask.copy(),
                                  alive.copy()))
        z = torch.randn(rows, generator=gen)
        uu = torch.rand(rows, generator=gen)
        u, g = policy(setup.actor, obs, mask, z, uu)
        obs, _, term, trunc, info = vec.step(env_action(u, g))
        mask = info["gear_mask"]
        alive &= ~(term | trunc)
    return snaps


def branch_env(setup: Setup, scenario: str, snap: Snapshot, rows: np.ndarray
               ) -> TruckACCVecEnv:
    """An env whose row i is a copy of the snapshot's row rows[i] (state and RNG)."""
    env = make_env(setup, scenario, len(rows))
    env.reset(seed=list(range(len(rows))))  # then overwritten row by row
    env.load_state_dict({
        "core": {k: np.asarray(v)[rows].copy() for k, v in snap.state["core"].items()},
        "rngs": [copy.deepcopy(snap.state["rngs"][j]) for j in rows],
        "needs_reset": np.zeros(len(rows), bool)})
    return env


def follow(setup: Setup, env: TruckACCVecEnv, act: np.ndarray, horizon: int,
           gen: torch.Generator, track: Callable[[int, np.ndarray, np.ndarray], None] | None = None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step the 2P branch rows (first action `act`, then the target actor with the same noise
    in both halves) for `horizon` steps: discounted return, first-step reward, rows alive at
    the end, and the bootstrap gamma^H V_target there (in the critic's unit); `track(k, obs,
    live)` sees every step's observation before the rows that ended are dropped."""
    P = len(act) // 2
    ret = np.zeros(2 * P)
    r_first = np.zeros(2 * P)
    disc = 1.0
    live = np.ones(2 * P, bool)
    ob, mk = env.core.observe(), env.core.gear_mask()
    for k in range(horizon):
        ob, r, term, trunc, info = env.step(act)
        if track is not None:
            track(k, ob, live)
        r = r * setup.reward_scale  # in the critic's unit (an exact no-op at 1.0)
        ret += disc * np.where(live, r, 0.0)
        if k == 0:
            r_first = r.copy()
        live &= ~(term | trunc)
        disc *= setup.gamma
        mk = info["gear_mask"]
        z, uu = torch.randn(P, generator=gen), torch.rand(P, generator=gen)
        u, g = policy(setup.actor, ob, mk, torch.cat([z, z]), torch.cat([uu, uu]))
        act = env_action(u, g)
    boot = np.where(live, disc * v_target(setup, ob, mk, gen), 0.0)
    return ret, r_first, live, boot


def branch(setup: Setup, scenario: str, snap: Snapshot, samples: int, horizon: int,
           gen: torch.Generator, change: int = DOWN) -> list[Pair]:
    """The (u, change) and (u, hold) branches of every live snapshot row where the change is
    allowed (change: DOWN or UP)."""
    src = np.flatnonzero(snap.alive & snap.mask[:, change] & snap.mask[:, HOLD])
    if not len(src):
        return []
    P = len(src) * samples
    pair_src = np.repeat(src, samples)  # pair -> snapshot row
    env = branch_env(setup, scenario, snap, np.concatenate([pair_src, pair_src]))  # change, hold
    ob, mk = env.core.observe(), env.core.gear_mask()
    assert np.allclose(ob[:P], snap.obs[pair_src]) and np.allclose(ob[P:], snap.obs[pair_src])

    # first action: the same u ~ pi(.|s) in both branches, the change in one and hold in the other
    z, uu = torch.randn(P, generator=gen), torch.rand(P, generator=gen)
    u0, _ = policy(setup.actor, ob[:P], mk[:P], z, uu)
    with torch.no_grad():
        o, ut = torch.as_tensor(ob[:P]), torch.as_tensor(u0)
        q_on = setup.critic.all_gears(o, ut).numpy()
        q_tg = setup.target_critic.all_gears(o, ut).numpy()
    act = env_action(np.concatenate([u0, u0]), np.repeat([change, HOLD], P))

    apart = np.zeros(P, int)
    start_gear = ob[:P, 3].copy()
    rejoin = np.full(P, "never", dtype=object)

    def track(k: int, ob: np.ndarray, live: np.ndarray) -> None:
        nonlocal apart
        both = live[:P] & live[P:]
        apart += both & (ob[:P, 3] != ob[P:, 3])
        met = both & (rejoin == "never") & (ob[:P, 3] == ob[P:, 3]) & (k > 0)
        rejoin[met & (ob[:P, 3] == start_gear)] = "undone"
        rejoin[met & (ob[:P, 3] != start_gear) & (ob[P:, 3] != start_gear)] = "followed"

    ret, r_first, live, boot = follow(setup, env, act, horizon, gen, track)

    o0 = snap.obs[pair_src]
    gears = np.rint(o0[:, 3] * env.core.gear_scale + env.core.gear_centre).astype(int)
    return [Pair(setup.path, scenario, snap.step, float(o0[p, 0] * V_SCALE), int(gears[p]),
                 bool(o0[p, 7] > 0.5), float(u0[p]), float(ret[p] - ret[P + p]),
                 float(ret[p] + boot[p] - ret[P + p] - boot[P + p]),
                 float(r_first[p] - r_first[P + p]),
                 float(q_on[p, change] - q_on[p, HOLD]), float(q_tg[p, change] - q_tg[p, HOLD]),
                 bool(live[p] and live[P + p]), int(apart[p]), str(rejoin[p]))
            for p in range(P)]


def after_change(setup: Setup, scenario: str, snap: Snapshot, change: int,
                 gen: torch.Generator) -> Snapshot:
    """The snapshot one step later, where every live row where `change` is allowed took it
    (torque u ~ pi), the others followed pi: the states just after a forced shift."""
    rows = np.arange(len(snap.alive))
    env = branch_env(setup, scenario, snap, rows)
    z, uu = torch.randn(len(rows), generator=gen), torch.rand(len(rows), generator=gen)
    u, g = policy(setup.actor, snap.obs, snap.mask, z, uu)
    forced = snap.alive & snap.mask[:, change]
    obs, _, term, trunc, info = env.step(env_action(u, np.where(forced, change, g)))
    return Snapshot(snap.step + 1, copy.deepcopy(env.state_dict()), obs.copy(),
                    info["gear_mask"].copy(), forced & ~(term | trunc))


def run(setup: Setup, rows: int, samples: int, horizon: int, snapshots: list[int],
        change: str = "down", after: str | None = None) -> list[Pair]:
    """Every pair of every training scenario of the checkpoint (the noise restarts at SEED);
    with `after`, at the states one step after that change was forced (see after_change)."""
    gen = torch.Generator().manual_seed(SEED)
    c = CHANGES[change]
    pairs: list[Pair] = []
    for name in setup.spec.scenarios:
        for snap in on_policy_snapshots(setup, name, rows, snapshots, gen):
            if after is not None:
                snap = after_change(setup, name, snap, CHANGES[after], gen)
            n = int((snap.alive & snap.mask[:, c] & snap.mask[:, HOLD]).sum())
            print(f"{name} step {snap.step}: {int(snap.alive.sum())} of {rows} rows alive, "
                  f"{change} allowed in {n}")
            pairs += branch(setup, name, snap, samples, horizon, gen, c)
    return pairs


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation (nan for fewer than 2 pairs or a constant side)."""
    if len(a) < 2 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def summary(label: str, pairs: list[Pair]) -> str:
    """One line: the true difference (mean, standard error) against both critics."""
    col = {f.name: np.array([getattr(p, f.name) for p in pairs]) for f in fields(Pair)}
    true = col["d_boot"]
    se = true.std() / np.sqrt(len(true))
    return (f"  {label:24s} n={len(pairs):4d}  true dQ (H-step) {col['d_ret'].mean():+.3f}  "
            f"(+boot) {true.mean():+.3f} ±{se:.3f}  first-step dr {col['d_r0'].mean():+.4f}  "
            f"critic online {col['q_online'].mean():+.3f}  target {col['q_target'].mean():+.3f}"
            f"  corr(online, true) {correlation(col['q_online'], true):+.2f}"
            f"  corr(target, true) {correlation(col['q_target'], true):+.2f}"
            f"  gears apart {col['apart'].mean():.0f} steps, rejoin undone / followed / never "
            f"{(col['rejoin'] == 'undone').mean():.2f} / {(col['rejoin'] == 'followed').mean():.2f}"
            f" / {(col['rejoin'] == 'never').mean():.2f}")


def report(pairs: list[Pair], scenarios: list[str]) -> list[str]:
    """Summary lines: all pairs, then per scenario and per in / out of sensor range."""
    lines = [summary("all", pairs)] if pairs else []
    for name in scenarios:
        of = [p for p in pairs if p.scenario == name]
        if of:
            lines.append(summary(name, of))
        for inr in (False, True):
            part = [p for p in of if p.in_range == inr]
            if part:
                lines.append(summary(f"  in_range={inr}", part))
    return lines


def save(path: str, pairs: list[Pair]) -> None:
    """Every pair as one CSV row."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, [f.name for f in fields(Pair)])
        w.writeheader()
        w.writerows(asdict(p) for p in pairs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--rows-per-scenario", type=int, default=16,
                   help="on-policy env rows per training scenario")
    p.add_argument("--samples", type=int, default=4, help="torque samples u ~ pi per state")
    p.add_argument("--horizon", type=int, default=150, help="branch steps H before the bootstrap")
    p.add_argument("--snapshots", type=int, nargs="+", default=[100, 300, 600], metavar="STEP",
                   help="agent steps of the on-policy run at which states are taken")
    p.add_argument("--change", choices=sorted(CHANGES), default="down",
                   help="the gear change branched against hold")
    p.add_argument("--after-change", choices=sorted(CHANGES), default=None,
                   help="branch at the states one step after this change was forced (e.g. "
                        "--after-change up --change down: does pi undo an upshift, and should "
                        "it?)")
    p.add_argument("--init-seed", type=int, default=None, metavar="SEED",
                   help="check the initial networks of a run with this seed instead")
    p.add_argument("--save", default=None, metavar="PATH", help="write every pair as CSV")
    a = p.parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        everything: list[Pair] = []
        for path in a.checkpoints:
            t0 = time.perf_counter()
            setup = load(path, a.init_seed)
            pairs = run(setup, a.rows_per_scenario, a.samples, a.horizon, a.snapshots, a.change,
                        a.after_change)
            nets = "its networks" if a.init_seed is None else f"initial, seed {a.init_seed}"
            print(f"{path} ({nets}): {len(pairs)} (s, u) pairs, H={a.horizon}, "
                  f"{time.perf_counter() - t0:.0f} s")
            print("\n".join(report(pairs, list(setup.spec.scenarios))))
            everything += pairs
    finally:
        torch.set_num_threads(threads)
    if a.save:
        save(a.save, everything)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
