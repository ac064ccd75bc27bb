"""Probe: validate trained policies with their own gear head and with the economy gearbox.

    python experiments/learning/auto_shift.py CHECKPOINT [CHECKPOINT ...]

The economy gearbox is the env option `shift="economy"` (`safeacc.shifting`, docs/physics.md):
it picks the fuel-optimal gear for the wheel torque the agent asks, and the agent's gear
choice is ignored. Run on policies trained with their own gear heads, this measures what the
gear heads cost (experiments/LOG.md, session 14: the shipped eco policies 9.01 -> 9.80
validation MPG). Until session 15 this script monkeypatched `ACCBatch` and also ran
`safeacc train` / `select` through the patch; `safeacc train --shift economy` does that now
(checked bit-identical to the patch, LOG session 15).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safeacc.selection import validate


def compare(paths: list[str], overrides: Mapping[str, Any] | None = None) -> list[tuple[Any, Any]]:
    """Validation (`safeacc.selection.validate`: 3 episodes per training scenario) of each
    policy with its own gear head and with the economy gearbox; printed and returned."""
    out = []
    for path in paths:
        own = validate(Path(path), overrides={**(overrides or {}), "shift": "agent"})
        auto = validate(Path(path), overrides={**(overrides or {}), "shift": "economy"})
        print(f"{path}: own gear head {own.mpg:.2f} MPG / return {own.episode_return:.0f}, "
              f"economy gearbox {auto.mpg:.2f} / {auto.episode_return:.0f} (violations "
              f"{own.violations} / {auto.violations}, collisions {own.collisions} / "
              f"{auto.collisions})", flush=True)
        out.append((own, auto))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    compare(p.parse_args(argv).checkpoints)
    return 0


if __name__ == "__main__":
    sys.exit(main())
