"""`safeacc train` under a variant of the paper's reward (an experiment, not the paper's
method): the fuel weight w_f and the in-range gap weight w_z of equations (17)/(18) scaled.

Made to test whether the reward is what keeps the RL from the PID's MPG (docs/agent.md,
session 4). Every other term and weight stays as SPEC section 4 fixes it; the evaluation
(`safeacc evaluate`, `scripts/select_checkpoint.py`) still scores the paper's reward. Run:

    python scripts/train_reward_variant.py --w-f 0.175 --w-z 0.1 -- --resume --out RUN ...

Everything after `--` goes to `safeacc train`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from safeacc.cli import main as safeacc_main
from safeacc.envs import acc


def variant_reward(w_f: float, w_z: float):
    """ACCBatch.reward with w_f and w_z replaced (the paper's: 0.175 and 0.325)."""

    def reward(self, z, in_range, fuel_rate, d_te, d_gear, violated, collision):
        v_set, tm = self.scenario.v_set_mps, self.truck
        common = (w_f * 0.1 ** (fuel_rate / tm.fuel_max_g_s)
                  + 0.075 * 0.1 ** (d_te / tm.peak_engine_torque_nm)
                  + 0.075 * 0.1 ** d_gear.astype(float))
        over = np.maximum(self.v - v_set, 0.0)
        r_in = w_z * 0.1 ** (z / self.z_sr) + 0.35 * 0.1 ** (over / v_set)
        r_out = 0.675 * 0.1 ** (np.abs(self.v - v_set) / v_set)
        r = common + np.where(in_range, r_in, r_out)
        if self.reward_mode == "shaping":
            r = r + np.where(collision, -10.0, np.where(violated, -1.0, 0.0))
        return r

    return reward


def main() -> int:
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--w-f", type=float, default=0.175, help="fuel weight (paper 0.175)")
    p.add_argument("--w-z", type=float, default=0.325, help="in-range gap weight (paper 0.325)")
    args = p.parse_args(argv[:split])
    acc.ACCBatch.reward = variant_reward(args.w_f, args.w_z)
    return safeacc_main(["train", *argv[split + 1:]])


if __name__ == "__main__":
    sys.exit(main())
