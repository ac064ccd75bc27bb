"""Probe (not the paper's setting): a gearbox that refuses a downshift for `--dwell` seconds
after an upshift, for every `safeacc` command run through this script.

    python experiments/learning/gear_dwell.py --dwell 10 train --profile paper --reward eco ...
    python experiments/learning/gear_dwell.py --dwell 10 select RUN

Why (experiments/LOG.md, session 12): under the eco policies an upshift while following is
worth about nothing, because the stochastic policy undoes 62-76 % of them within a few steps,
so the gear head never sees the fuel a higher gear saves. With a dwell, one upshift decision
carries that gear for at least `--dwell` s (as real AMT shift logic, and the PID's own
hunting guard, do). The refused downshift is masked out of `info["gear_mask"]` (so masked
policies never pick it) and turned into "hold" if asked for anyway; a downshift the engine's
speed range forces still happens. The time since the last upshift is not observed and not in
the env's state_dict, so a `--resume` restarts every row's dwell clock: train probes in one go.
The patch is applied to `ACCBatch` in this process only; evaluate a probe's policies through
this script with the same `--dwell`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from safeacc import cli
from safeacc.envs.core import ACCBatch


@contextmanager
def gearbox_dwell(dwell_s: float) -> Iterator[None]:
    """Within the block, ACCBatch refuses a downshift within dwell_s of an upshift."""
    step, mask, reset_row = ACCBatch.step, ACCBatch.gear_mask, ACCBatch.reset_row

    def since_up(self: ACCBatch) -> np.ndarray:
        if getattr(self, "_since_up_s", None) is None:
            self._since_up_s = np.full(self.n, np.inf)
        return self._since_up_s

    def gear_mask(self: ACCBatch) -> np.ndarray:
        m = mask(self)
        m[:, 0] &= since_up(self) >= dwell_s - 1e-9
        return m

    def patched_step(self: ACCBatch, actions: np.ndarray, rngs: list[Any]
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.array(actions, dtype=float).reshape(self.n, 2)
        refused = (a[:, 1] < -0.5) & ~gear_mask(self)[:, 0]
        a[:, 1] = np.where(refused, 0.0, a[:, 1])
        gear0 = self.gear.copy()
        reward, collision, info = step(self, a, rngs)
        self._since_up_s = np.where(self.gear > gear0, 0.0,
                                    since_up(self) + self.n_sub * self.dt)
        info["gear_overridden"] = info["gear_overridden"] | refused
        info["gear_mask"] = gear_mask(self)
        return reward, collision, info

    def patched_reset_row(self: ACCBatch, row: int, rng: np.random.Generator) -> None:
        reset_row(self, row, rng)
        since_up(self)[row] = np.inf

    ACCBatch.gear_mask = gear_mask  # type: ignore[method-assign]
    ACCBatch.step = patched_step  # type: ignore[method-assign]
    ACCBatch.reset_row = patched_reset_row  # type: ignore[method-assign]
    try:
        yield
    finally:
        ACCBatch.gear_mask, ACCBatch.step, ACCBatch.reset_row = (  # type: ignore[method-assign]
            mask, step, reset_row)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dwell", type=float, required=True, metavar="S",
                   help="seconds after an upshift during which a downshift is refused")
    p.add_argument("command", nargs=argparse.REMAINDER, help="a safeacc command and its args")
    a = p.parse_args(argv)
    if a.dwell < 0 or not np.isfinite(a.dwell):
        p.error(f"--dwell must be a finite number >= 0, got {a.dwell}")
    with gearbox_dwell(a.dwell):
        return cli.main(a.command)


if __name__ == "__main__":
    sys.exit(main())
