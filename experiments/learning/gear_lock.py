"""Where a deterministic gear head locks: a policy's gear-change probabilities out of sensor
range on highway-eval (v_set 25 m/s), in gear g just below the top speed the gearbox keeps it
in that gear, per mass. "hold" as the argmax there, with the upshift open, is a lock: the
truck stays at the gear's engine-speed limit below v_set for good (README, Table 3: rl-ecbf
seed 0 at 8 t in gear 5), where a sampling policy would upshift within a few steps.

    python experiments/learning/gear_lock.py CHECKPOINT [--gears 4 5 6] [--masses 8000 9000]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from safeacc.agents.policy import load_controller
from safeacc.envs.acc import TruckACCEnv
from safeacc.evaluate import policy_env_kwargs


@dataclass(frozen=True)
class Probe:
    mass_kg: float
    gear: int
    v_mps: float
    prob: np.ndarray  # p(down, hold, up)
    mask: np.ndarray  # which changes the gearbox would carry out

    @property
    def choice(self) -> int:
        """The deterministic controller's change: the likeliest allowed one (0/1/2)."""
        return int(np.argmax(np.where(self.mask, self.prob, -1.0)))

    @property
    def locked(self) -> bool:
        return self.choice == 1 and bool(self.mask[2])


def probes(checkpoint: str | Path, gears: list[int], masses: list[float],
           below_mps: float = 0.1) -> list[Probe]:
    """One probe per (mass, gear): the policy's gear head at the gear's top speed less
    `below_mps`, far out of range, on flat road."""
    ctrl = load_controller(checkpoint)
    env = TruckACCEnv("highway-eval", **policy_env_kwargs(checkpoint))
    env.reset(seed=0)
    core = env.core
    speeds = np.linspace(0.1, 40.0, 3991)  # 0.01 m/s grid
    lowest, _ = core.truck.valid_gear_range(speeds)
    out = []
    for m in masses:
        for g in gears:
            v = float(speeds[lowest <= g].max()) - below_mps
            core.v[:], core.gear[:], core.mass[:] = v, g, m
            core.lead_offset[:] = 5000.0 - core.lead.position(core.t)  # far out of range
            mask = core.gear_mask()
            with torch.no_grad():
                _, _, logits = ctrl.actor(torch.as_tensor(core.observe()), torch.as_tensor(mask))
            out.append(Probe(float(m), int(g), v, torch.softmax(logits, -1)[0].numpy(), mask[0]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--gears", type=int, nargs="+", default=[3, 4, 5, 6, 7, 8])
    p.add_argument("--masses", type=float, nargs="+",
                   default=[5000, 6000, 7000, 8000, 9000, 10000])
    p.add_argument("--below", type=float, default=0.1,
                   help="m/s below the gear's top speed at which to probe")
    a = p.parse_args(argv)
    rows = probes(a.checkpoint, a.gears, a.masses, a.below)
    print(f"{a.checkpoint}: p(down hold up) out of range, {a.below:g} m/s below each gear's "
          "top speed; * = the deterministic choice, [x] = refused, LOCK = holds with up open")
    for r in rows:
        cells = " ".join(("*" if k == r.choice else " ")
                         + (f"{x:.2f}" if r.mask[k] else f"[{x:.2f}]")
                         for k, x in enumerate(r.prob))
        print(f"{r.mass_kg / 1000:4.0f} t gear {r.gear:2d} {r.v_mps:5.1f} m/s  {cells}"
              + ("  LOCK" if r.locked else ""))
    print(f"locks: {sum(r.locked for r in rows)} of {len(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
