"""Where the fuel goes, as energy: wheel energy put in and braked away, by sensor range.

Drives the Table 2 eval episodes (9 t) with the PID (unfiltered, as in Table 2) and an HMPO
policy (ECBF filter) and splits each by whether the lead is in sensor range: traction energy,
braked energy, fuel, and fuel per MJ of traction on the agent steps that pull. Energy braked
away was bought with fuel first; fuel per MJ shows the gears. Run:

    python experiments/energy_split.py [CHECKPOINT]    (default: the shipped rl-ecbf policy)
"""

from __future__ import annotations

import argparse
from typing import Any

import torch

from safeacc.agents.policy import load_controller
from safeacc.controllers.pid import PIDController
from safeacc.evaluate import make_env
from safeacc.pretrained import default_checkpoint
from safeacc.rollout import run_episode

KEYS = ("traction_energy_j", "braking_energy_j", "fuel_g")


def split_episode(env: Any, controller: Any) -> dict[str, dict[str, float]]:
    """Sums of KEYS (and fuel on pulling steps) over one episode, per sensor range."""
    sums = {r: dict.fromkeys((*KEYS, "fuel_pulling_g"), 0.0) for r in ("out", "in")}

    def add(info: dict[str, Any]) -> None:
        part = sums["in" if info["in_range"] else "out"]
        for k in KEYS:
            part[k] += info[k]
        if info["traction_energy_j"] > info["braking_energy_j"]:
            part["fuel_pulling_g"] += info["fuel_g"]

    run_episode(env, controller, seed=0, on_step=add)
    return sums


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", nargs="?", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_controller(args.checkpoint or default_checkpoint("rl-ecbf"))
    print(f"{'scenario':13s} {'controller':8s} {'range':5s} {'in MJ':>7s} {'braked MJ':>9s} "
          f"{'fuel g':>7s} {'pulling g':>9s} {'g/MJ':>6s}")
    for sc in ("highway-eval", "urban-eval"):
        for name, safety in (("PID", "none"), ("RL+ECBF", "ecbf")):
            env = make_env(sc, filter=None if safety == "none" else safety)
            ctrl = PIDController(env.unwrapped) if name == "PID" else policy
            for rng, s in split_episode(env, ctrl).items():
                e_in = s["traction_energy_j"] / 1e6
                print(f"{sc:13s} {name:8s} {rng:5s} {e_in:7.1f} {s['braking_energy_j'] / 1e6:9.1f} "
                      f"{s['fuel_g']:7.0f} {s['fuel_pulling_g']:9.0f} "
                      f"{s['fuel_pulling_g'] / max(e_in, 1e-9):6.1f}")


if __name__ == "__main__":
    main()
