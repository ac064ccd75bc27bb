"""Does the critic's gear preference agree with the returns in its own replay? (issue 16)

    python experiments/learning/gear_mc.py CHECKPOINT [...] [--horizon 400] [--truncate 0 20]

For the replayed rows where both "down" and "hold" were allowed: the Monte-Carlo return
(gamma and reward_scale of the run, rows at least `horizon` steps before a cut) of the rows
whose stored gear change was "down" minus that of the "hold" rows, compared within bins of
(v_set, 3 m/s of speed, gear, in range, replay age) and averaged with the bins' smaller count
as weight; and the critic's Q(s, u, down) - Q(s, u, hold) at the stored torque of the same
matched rows, with the same weights. Training scenarios only (the replay holds nothing else).

Why the age strata (`AGE_STRATA` = 8 equal slices of the replay, oldest first): row age
confounds the comparison. Most "down" rows were logged early by the near-uniform gear policy,
which shifts at random, and most "hold" rows later by a better policy, so without the strata
"down" looks worse by the difference between the two behaviours (pR1 at 50 k: MC down-hold
-0.90 without the strata, -0.21 with them). Rows of one stratum come from nearly one behaviour.

What this still is not: a comparison at the same states. Past the early strata the behaviour
chose "down" for a reason, so the down and hold rows of a bin are different states; and MC
measures Q of the behaviour mixture, not Q^pi of the current target policy that the critic
estimates. Use it as a coarse look at the replay. The sound check of the critic's gear
difference is gear_branch.py (both gears branched from the same state under pi_target)."""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner
from safeacc.agents.replay import SequenceReplay
from safeacc.envs.core import V_SCALE

AGE_STRATA = 8  # replay age strata (0 = no stratification)


def truncated_returns(rows: dict[str, np.ndarray], gamma: float, k_max: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """sum_{k < k_max} gamma^k r_{t+k} within the episode, and which rows have k_max steps
    (or their episode's termination) ahead: the value a critic that sees k_max steps has."""
    r, end, term = rows["reward"].astype(np.float64), rows["end"], rows["terminated"]
    E, n = r.shape
    out = np.zeros((E, n))
    alive = np.ones((E, n), bool)  # no episode end strictly before t + k
    ok = np.zeros((E, n), bool)
    for k in range(k_max):
        idx = np.arange(n) + k
        inside = idx < n
        idx = np.minimum(idx, n - 1)
        rk = np.where(inside & alive, r[:, idx], 0.0)
        out += gamma**k * rk
        ended = inside & alive & end[:, idx]
        ok |= ended & term[:, idx]
        alive &= inside & ~end[:, idx]
    return out, ok | alive


def analyse(path: str, horizon: int, truncate: int = 0) -> str:
    d = load_checkpoint(path)
    cfg = HMPOConfig.from_dict(d["agent"])
    rs = d["replay"]
    replay = SequenceReplay(int(rs["num_envs"]), int(rs["num_envs"]) * int(rs["per_env"]),
                            int(rs["obs_dim"]), int(rs["seq_len"]))
    replay.load_state_dict(rs)
    rows = replay.rows()
    if truncate:
        ret, ok = truncated_returns(rows, cfg.gamma, truncate)
    else:
        ret, ok = replay.discounted_returns(cfg.gamma, horizon)
    ret = ret * cfg.reward_scale
    learner = HMPOLearner(int(rs["obs_dim"]), cfg)
    learner.load_state_dict(d["learner"])
    obs, gear, mask = rows["obs"], rows["gear"], rows["gear_mask"]
    n_env, n = gear.shape
    # row age in eighths of the replay: rows of one stratum come from (nearly) one behaviour
    age = np.broadcast_to(np.arange(n) * AGE_STRATA // n, (n_env, n))
    sel = ok & mask[..., 0] & mask[..., 1] & (gear <= 1)
    o, g, r, u, a = obs[sel], gear[sel], ret[sel], rows["torque"][sel], age[sel]
    with torch.no_grad():
        q = learner.critic.all_gears(torch.as_tensor(o), torch.as_tensor(u)).numpy()
    keys = zip(np.round(o[:, 6] * V_SCALE), np.floor(o[:, 0] * V_SCALE / 3.0),
               np.round(o[:, 3], 3), o[:, 2] < 1.0, a, strict=True)
    bins: dict[tuple, list[list[int]]] = defaultdict(lambda: [[], []])
    for i, k in enumerate(keys):
        bins[k][int(g[i])].append(i)
    dqs = q[:, 0] - q[:, 1]
    num = den = dqn = 0.0
    for down, hold in bins.values():
        if down and hold:
            w = min(len(down), len(hold))
            num += w * (r[down].mean() - r[hold].mean())
            dqn += w * dqs[down + hold].mean()  # the critic on the same matched rows
            den += w
    mc = num / den if den else float("nan")
    dq = dqn / den if den else float("nan")
    return (f"{path}: {sel.sum()} rows, {int(den)} matched; MC down-hold {mc:+.3f}, "
            f"critic Q(down)-Q(hold) {dq:+.3f}, mean Q {float(q[:, :2].mean()):.2f}, "
            f"mean MC return {float(r.mean()):.2f}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--horizon", type=int, default=400)
    p.add_argument("--truncate", type=int, nargs="*", default=[0], metavar="K",
                   help="also K-step truncated returns (0 = the full discounted return)")
    a = p.parse_args()
    for path in a.checkpoints:
        for k in a.truncate:
            print(f"[K={k or 'full'}] " + analyse(path, a.horizon, k))


if __name__ == "__main__":
    main()
