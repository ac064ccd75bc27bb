"""Where a policy's gear shifts happen on the eval scenarios (9 t, ECBF), next to the PID's:
shifts in and out of sensor range, and "round trips" (a shift undone within `--within` s),
the signature of a gear head hunting between two gears; and how sure the gear head is of the
change it picks (median probability of the argmax, in and out of range), since the
deterministic policy flips whenever two near-equal choices swap; and the gear choice's excess
fuel ("xs"): what the gears driven burn over the best valid gear for the same wheel torque and
speed, from the engine map, and how often the head stays below that gear in range with an
upshift open. Measures; changes nothing but under the `--min-shift-prob` and `--dwell` probes.
`--scenarios highway-train urban-train --seed 10000` measures on validation episodes instead.

    python experiments/learning/gear_hunting.py CHECKPOINT [CHECKPOINT ...] [--within 10]
        [--min-shift-prob P] [--dwell S] [--scenarios NAME ...] [--seed N]
"""

from __future__ import annotations

import argparse
from collections import Counter
from typing import Any

import numpy as np
import torch

from safeacc.agents.policy import HMPOController, load_controller
from safeacc.controllers.pid import PIDController
from safeacc.envs.acc import TruckACCEnv
from safeacc.evaluate import policy_env_kwargs
from safeacc.rollout import run_episode
from safeacc.safety import SafetyFilter


def shift_stats(trace: dict[str, np.ndarray], within_s: float) -> dict[str, Any]:
    """Shift counts in / out of range, round trips, and the gear pairs shifted between most."""
    gear, t, in_range = trace["gear"], trace["time_s"], trace["in_range"] > 0.5
    idx = np.flatnonzero(np.diff(gear) != 0) + 1
    steps = np.sign(gear[idx] - gear[idx - 1])
    trips = int(np.sum((steps[1:] == -steps[:-1]) & (t[idx[1:]] - t[idx[:-1]] <= within_s)))
    pairs = Counter(tuple(sorted((int(gear[i - 1]), int(gear[i])))) for i in idx)
    top = pairs.most_common(3)
    return {"shifts": len(idx), "in_range": int(in_range[idx].sum()),
            "out_of_range": int((~in_range[idx]).sum()), "round_trips": trips,
            "top_pairs": ", ".join(f"{a}-{b}: {n}" for (a, b), n in top)}


class GearProbabilities:
    """The deterministic policy, recording its gear head's (masked) probabilities per step."""

    def __init__(self, policy: HMPOController, min_shift_prob: float = 0.0) -> None:
        self.policy, self.min_shift_prob = policy, min_shift_prob
        self.probs: list[np.ndarray] = []
        self.up_open: list[bool] = []  # whether the gearbox would carry out an upshift

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        self.policy.reset(obs, info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        self.up_open.append(bool(np.asarray(info.get("gear_mask", (True,) * 3))[2]))
        mask = info.get("gear_mask") if self.policy.use_gear_mask else None  # as act() does
        m = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=bool))[None]
        with torch.no_grad():
            _, _, logits = self.policy.actor(torch.as_tensor(np.asarray(obs, np.float32))[None], m)
        prob = torch.softmax(logits, -1)[0].numpy()
        self.probs.append(prob)
        action = self.policy.act(obs, info)
        if action[1] != 0 and prob.max() < self.min_shift_prob:  # the probe: an unsure shift
            action = np.array([action[0], 0.0], dtype=np.float32)  # becomes "hold"
        return action


def best_gears(trace: dict[str, np.ndarray], truck: Any, mass_kg: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per step: the fuel rate of the gear driven, that of the best valid gear for the same
    wheel torque and speed (the engine map), and that gear; NaN / 0 where none delivers it."""
    gears = np.arange(1, truck.p.n_gears + 1)
    v, g, t = trace["v_host"], trace["gear"].astype(int), trace["traction_torque_nm"]
    here, best = np.full(len(v), np.nan), np.full(len(v), np.nan)
    best_gear = np.zeros(len(v), dtype=int)
    for i in range(len(v)):
        lo, hi = truck.valid_gear_range(v[i])
        cand = gears[(gears >= lo) & (gears <= hi)]
        t_min, t_max = truck.traction_limits(v[i], cand, mass_kg)
        ok = (t[i] >= t_min) & (t[i] <= t_max)
        if ok.any() and g[i] in cand:
            fuel = truck.operating_point(v[i], cand, mass_kg, np.full(cand.shape, t[i]))
            k = int(np.argmin(np.where(ok, fuel.fuel_rate_g_s, np.inf)))
            best[i], best_gear[i] = fuel.fuel_rate_g_s[k], cand[k]
            here[i] = fuel.fuel_rate_g_s[cand == g[i]][0]
    return here, best, best_gear


def gear_excess(trace: dict[str, np.ndarray], truck: Any, mass_kg: float) -> dict[str, float]:
    """Fuel the gears driven burn over the best valid gear for the same wheel torque and
    speed, in % of the latter, in and out of range (static: the engine map at each step)."""
    here, best, _ = best_gears(trace, truck, mass_kg)
    return excess_percent(here, best, trace["in_range"] > 0.5)


def excess_percent(here: np.ndarray, best: np.ndarray, in_range: np.ndarray) -> dict[str, float]:
    """`gear_excess` from `best_gears`' per-step fuel rates."""
    ok = np.isfinite(best)
    return {k: 100.0 * (here[sel & ok].sum() / max(best[sel & ok].sum(), 1e-9) - 1.0)
            for k, sel in (("in", in_range), ("out", ~in_range))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--within", type=float, default=10.0, help="round-trip window [s]")
    p.add_argument("--min-shift-prob", type=float, default=0.0,
                   help="probe: hold instead of a shift the gear head picks with less than "
                        "this probability (how much of the hunting is indecision)")
    p.add_argument("--dwell", type=float, default=0.0, metavar="S",
                   help="run the policies (not the PID) with gear_dwell_s = S (a downshift "
                        "refused for S s after an upshift; default: the policy's own)")
    p.add_argument("--scenarios", nargs="+", default=["highway-eval", "urban-eval"])
    p.add_argument("--seed", type=int, default=0, help="episode seed (validation: 10000)")
    a = p.parse_args()
    torch.set_num_threads(1)
    print(f"{'scenario':13s} {'controller':28s} {'MPG':>5s} {'shifts':>6s} {'in rng':>6s} "
          f"{'out rng':>7s} {'trips':>5s} {'p in':>5s} {'p out':>5s} {'xs in':>6s} "
          f"{'xs out':>6s}  most shifted pairs")
    for sc in a.scenarios:
        for name in [*a.checkpoints, "PID"]:
            pid = name == "PID"
            kw = {} if pid else policy_env_kwargs(name)  # the action map it was trained with
            if a.dwell and not pid:
                kw["gear_dwell_s"] = a.dwell
            env = TruckACCEnv(sc, mass_kg=9000.0, **kw)
            if not pid:  # the PID runs unfiltered, as in Table 2 (evaluate.default_filter)
                env = SafetyFilter(env)
            ctrl = PIDController(env.unwrapped) if pid else GearProbabilities(
                load_controller(name), a.min_shift_prob)
            s, trace = run_episode(env, ctrl, seed=a.seed)
            st = shift_stats(trace, a.within)
            inr = trace["in_range"] > 0.5
            here, best, best_gear = best_gears(trace, env.unwrapped.truck, 9000.0)
            xs = excess_percent(here, best, inr)
            sure, below = "    -     -", ""
            if not pid:  # median probability of the chosen gear change, in / out of range
                p_max = np.max(ctrl.probs, axis=1)
                sure = f"{np.median(p_max[inr]):5.2f} {np.median(p_max[~inr]):5.2f}"
                # in range below the best gear: is "up" what the head then asks for?
                low = (trace["gear"] < best_gear) & inr
                p_up = np.array(ctrl.probs)[1:, 2][low[:-1]]  # the next decision's p(up)
                up_open = np.array(ctrl.up_open)[1:][low[:-1]]
                below = (f"; {low.sum()} in-range steps below the best gear, upshift open at "
                         f"{up_open.mean() if up_open.size else float('nan'):.0%}, median p(up) "
                         f"next {np.median(p_up) if p_up.size else float('nan'):.2f}")
            print(f"{sc:13s} {name.split('/')[-1][:28]:28s} {s['mpg']:5.2f} {st['shifts']:6d} "
                  f"{st['in_range']:6d} {st['out_of_range']:7d} {st['round_trips']:5d} {sure} "
                  f"{xs['in']:5.1f}% {xs['out']:5.1f}%  {st['top_pairs']}{below}")


if __name__ == "__main__":
    main()
