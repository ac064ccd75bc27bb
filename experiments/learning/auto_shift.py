"""Probe (not the paper's setting): the gearbox shifts itself, fuel-optimally, for every
`safeacc` command run through this script; the agent commands torque only.

    python experiments/learning/auto_shift.py train --profile paper --reward eco --safety ecbf ...
    python experiments/learning/auto_shift.py select RUN
    python experiments/learning/auto_shift.py compare CHECKPOINT [CHECKPOINT ...]

Why (experiments/LOG.md, session 14): the critic does not resolve the gear changes' values
(fitted to a frozen eco policy, its up - hold has correlation ~0 with the branched truth,
per_gear and dueling alike), while the eco torque heads driven through the PID's fuel-optimal
gear logic beat the PID on both eval scenarios (session 11, 8.39 / 8.26 MPG). Here the env
does that shifting: the agent's torque action is read as today (the wheel torque of the gear
in force, SPEC 4's truck map), the gearbox picks the valid gear that burns least for that
wheel torque (within its traction limits) and moves one gear towards it per agent step, with
the PID's rules (`PIDGains`): a shift must save `shift_penalty` of the fuel rate, no shift
back against the last one within `min_dwell_s`, none for a braking torque; a full-traction
request (a >= 0.999) that a lower gear could serve better kicks down. The torque is then
re-expressed in the new gear, so the wheel torque is the one the agent asked for. The agent's
gear choice is masked to "hold" (`info["gear_mask"]` = hold only) and ignored. The shift
clocks are not in the env's state_dict (a `--resume` restarts them): train probes in one go.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from safeacc import cli
from safeacc.controllers.pid import PIDGains
from safeacc.envs.core import ACCBatch
from safeacc.selection import validate

KICKDOWN_A = 0.999


def economy_gear(core: ACCBatch, a: np.ndarray, since: np.ndarray, last: np.ndarray,
                 gains: PIDGains) -> tuple[np.ndarray, np.ndarray]:
    """(gear change -1/0/+1, re-expressed torque action) for every row."""
    tm, n = core.truck, core.n
    grade = core.grade_at(core.x_host)
    a0 = np.clip(np.where(np.isfinite(a), a, 0.0), -1.0, 1.0)
    want = core.torque_map.torque(a0, core.v, core.gear, core.mass, grade)  # [n]
    gears = np.arange(1, tm.p.n_gears + 1)
    lo, hi = tm.valid_gear_range(core.v)
    valid = (gears[None] >= lo[:, None]) & (gears[None] <= hi[:, None])  # [n, G]
    v2, m2 = core.v[:, None], core.mass[:, None]
    t_min, t_max = tm.traction_limits(v2, gears[None], m2)
    fuel = tm.operating_point(v2, gears[None], m2, want[:, None]).fuel_rate_g_s
    feasible = valid & (want[:, None] <= t_max + 1e-6) & (want[:, None] >= t_min - 1e-6)
    cost = np.where(feasible, fuel, np.inf)
    best = np.argmin(cost, axis=1) + 1
    strongest = np.argmax(np.where(valid, t_max, -np.inf), axis=1) + 1
    rows = np.arange(n)
    here = core.gear - 1
    here_ok = feasible[rows, here]
    kick = (a0 >= KICKDOWN_A) & (t_max[rows, strongest - 1] > t_max[rows, here] * 1.001)
    target = np.where(feasible.any(axis=1), best, strongest)
    reverse = np.sign(target - core.gear) == -last
    settled = (since >= gains.min_dwell_s) | ~reverse
    worth = cost[rows, target - 1] < cost[rows, here] * (1.0 - gains.shift_penalty)
    keep = here_ok & (~settled | ~worth | (want < 0))
    target = np.where(kick, strongest, np.where(keep, core.gear, target))
    step = np.sign(target - core.gear).astype(int)
    new_gear = core.gear + step
    a1 = core.torque_map.action(want, core.v, new_gear, core.mass, grade)
    return step, np.where(np.isfinite(a), a1, a)


@contextmanager
def auto_shift(gains: PIDGains | None = None) -> Iterator[None]:
    """Within the block, ACCBatch shifts by `economy_gear` and offers the agent "hold" only."""
    g = gains or PIDGains()
    step, mask, reset_row = ACCBatch.step, ACCBatch.gear_mask, ACCBatch.reset_row

    def clocks(self: ACCBatch) -> tuple[np.ndarray, np.ndarray]:
        if getattr(self, "_auto_since", None) is None:
            self._auto_since, self._auto_last = np.full(self.n, np.inf), np.zeros(self.n, int)
        return self._auto_since, self._auto_last

    def gear_mask(self: ACCBatch) -> np.ndarray:
        m = np.zeros((self.n, 3), dtype=bool)
        m[:, 1] = True
        return m

    def patched_step(self: ACCBatch, actions: np.ndarray, rngs: list[Any]
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.array(actions, dtype=float).reshape(self.n, 2)
        since, last = clocks(self)
        change, a[:, 0] = economy_gear(self, a[:, 0], since, last, g)
        a[:, 1] = change
        gear0 = self.gear.copy()
        reward, collision, info = step(self, a, rngs)
        shifted = np.sign(self.gear - gear0).astype(int)
        self._auto_since = np.where(shifted != 0, 0.0, since + self.n_sub * self.dt)
        self._auto_last = np.where(shifted != 0, shifted, last)
        info["gear_mask"] = gear_mask(self)
        return reward, collision, info

    def patched_reset_row(self: ACCBatch, row: int, rng: np.random.Generator) -> None:
        reset_row(self, row, rng)
        since, last = clocks(self)
        since[row], last[row] = np.inf, 0

    ACCBatch.gear_mask = gear_mask  # type: ignore[method-assign]
    ACCBatch.step = patched_step  # type: ignore[method-assign]
    ACCBatch.reset_row = patched_reset_row  # type: ignore[method-assign]
    try:
        yield
    finally:
        ACCBatch.gear_mask, ACCBatch.step, ACCBatch.reset_row = (  # type: ignore[method-assign]
            mask, step, reset_row)


def compare(paths: list[str]) -> None:
    """Validation (`safeacc.selection.validate`: 3 episodes per training scenario) of each
    policy with its own gear head and with the economy gearbox."""
    for path in paths:
        own = validate(Path(path))
        with auto_shift():
            auto = validate(Path(path))
        print(f"{path}: own gear head {own.mpg:.2f} MPG / return {own.episode_return:.0f}, "
              f"economy gearbox {auto.mpg:.2f} / {auto.episode_return:.0f} (violations "
              f"{own.violations} / {auto.violations}, collisions {own.collisions} / "
              f"{auto.collisions})", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", nargs=argparse.REMAINDER,
                   help="a safeacc command and its args, or: compare CHECKPOINT ...")
    a = p.parse_args(argv)
    if a.command[:1] == ["compare"]:
        compare(a.command[1:])
        return 0
    with auto_shift():
        return cli.main(a.command)


if __name__ == "__main__":
    sys.exit(main())
