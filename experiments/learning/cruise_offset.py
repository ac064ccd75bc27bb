"""Why an eco policy cruises below v_set with no lead in range (LOG.md session 17): at a real
out-of-range cruise state of the run's env, the host speed moved by delta, the actor's torque
mean and the critic's best torque over a grid, with the critic's gain from it; and the
critic's value at the policy's action across delta (does it see what 0.35 m/s costs?).

    python experiments/learning/cruise_offset.py FULL_CHECKPOINT [--scenario highway-train]
        [--policies POLICY...]

`--policies` (policy files, e.g. RUN/policies/policy_*.pt or shipped ones) adds, at the same
state, each actor's cruise equilibrium: the delta where its torque mean crosses 0 (a = 0
holds the speed, SPEC 4), i.e. the speed offset it settles at; and with `--what-if` what that
offset costs on the highway-train validation episodes (`safeacc select`'s): each policy as it
is and with its speed input shifted by the offset whenever the lead is out of range (so it
settles at v_set there), eco return / MPG / gap (a measurement, never a controller to ship).

The state: the PID drives the run's env (seed 10000, a validation seed) to the first agent step
after 50 that is out of range within 0.1 m/s of v_set; only the speed input is then changed.
Critic values in env-reward units (divided by the run's reward_scale), gear change "hold".
Prints only.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.controllers.pid import PIDController
from safeacc.envs.core import OBSERVATION_SPACE, V_SCALE
from safeacc.selection import Validation, run_env_spec, validate_policy
from safeacc.training.envspec import EnvSpec

try:  # run as a script: experiments/learning is on sys.path
    import gear_branch as gb
except ModuleNotFoundError:  # imported as learning.cruise_offset (experiments/ on sys.path)
    from learning import gear_branch as gb

DELTAS = (-1.5, -1.0, -0.7, -0.5, -0.35, -0.2, -0.1, 0.0, 0.1, 0.2, 0.5)
GRID = np.linspace(-0.3, 0.3, 121)


def cruise_state(spec: EnvSpec, scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """An out-of-range cruise observation of the run's env (and its gear mask)."""
    env = spec.make(scenario)
    obs, info = env.reset(seed=10000)
    pid = PIDController(env.unwrapped)
    pid.reset(obs, info)
    for k in range(20_000):
        obs, _, term, trunc, info = env.step(np.asarray(pid.act(obs, info), dtype=np.float32))
        if k > 50 and obs[7] < 0.5 and abs(obs[0] - obs[6]) * V_SCALE < 0.1:
            return np.asarray(obs, np.float32), np.asarray(info["gear_mask"], bool)
        if term or trunc:
            break
    raise SystemExit(f"{scenario}: the PID never cruised out of range at v_set")


def at_offset(obs: np.ndarray, delta_mps: float) -> np.ndarray:
    """`obs` with the host speed input at v_set + delta_mps (nothing else changed)."""
    o = obs.copy()
    o[0] = obs[6] + delta_mps / V_SCALE
    return o


def torque_mean(act: Callable[..., np.ndarray], mask: np.ndarray) -> Callable[[np.ndarray],
                                                                               float]:
    """One observation -> the batched policy `act`'s torque action there (gear mask `mask`)."""
    return lambda o: float(act(o[None], {"gear_mask": mask[None]})[0, 0])


def table(setup: gb.Setup, obs: np.ndarray, mask: np.ndarray) -> list[dict[str, float]]:
    """Per delta: actor mean / std, the critic's argmax torque and Q gain, Q at the mean."""
    rows = []
    for d in DELTAS:
        ot = torch.as_tensor(at_offset(obs, d))[None]
        with torch.no_grad():
            mean, std, _ = setup.actor(ot, torch.as_tensor(mask)[None])
            us = torch.as_tensor(np.append(GRID, float(mean)), dtype=torch.float32)
            q = setup.critic.all_gears(ot.expand(us.numel(), -1), us)[:, gb.HOLD]
        q = q.numpy() / setup.reward_scale
        best = int(np.argmax(q[:-1]))
        rows.append({"delta": d, "mean": float(mean), "std": float(std),
                     "best": float(GRID[best]), "gain": float(q[best] - q[-1]),
                     "q_mean": float(q[-1])})
    return rows


def equilibrium(act: Callable[[np.ndarray], float], obs: np.ndarray) -> float:
    """The speed offset [m/s] where the torque mean act(obs) crosses 0, interpolated over
    DELTAS (NaN if it does not cross there)."""
    a = [act(at_offset(obs, d)) for d in DELTAS]
    for k in range(len(DELTAS) - 1):
        if a[k] >= 0.0 > a[k + 1]:
            return DELTAS[k] + (DELTAS[k + 1] - DELTAS[k]) * a[k] / (a[k] - a[k + 1])
    return float("nan")


def centred(act: Callable[..., np.ndarray], offset_mps: float) -> Callable[..., np.ndarray]:
    """`act` with the speed input shifted by offset_mps out of range: it settles at v_set."""
    def shifted(obs: np.ndarray, info: dict | None = None) -> np.ndarray:
        o = np.array(obs, dtype=np.float32)
        out = o[:, 7] < 0.5
        o[out, 0] += offset_mps / V_SCALE
        return act(o, info)
    return shifted


def what_if(path: str, offset_mps: float, scenario: str = "highway-train",
            episodes: int = 3) -> list[Validation]:
    """The validation of `scenario`'s episodes: the policy as it is, then centred on v_set
    out of range."""
    spec, _ = run_env_spec(load_checkpoint(path))
    act = load_controller(path, OBSERVATION_SPACE.shape[0]).act_batch
    return [validate_policy(fn, spec, (scenario,), episodes, label=Path(path))
            for fn in (act, centred(act, offset_mps))]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--scenario", default="highway-train")
    p.add_argument("--policies", nargs="*", default=[])
    p.add_argument("--what-if", action="store_true")
    a = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    setup = gb.load(a.checkpoint)
    obs, mask = cruise_state(setup.spec, a.scenario)
    print(f"{a.checkpoint}: {a.scenario}, v_set {obs[6] * V_SCALE:.2f} m/s, gear "
          f"{setup.spec.make(a.scenario).unwrapped.decode_observation(obs)['gear']}, gamma "
          f"{setup.gamma}; a persistent 0.35 m/s offset costs eco about 0.065 / step, "
          f"{0.065 / (1 - setup.gamma):.1f} discounted")
    print(f"{'delta m/s':>9} {'mean a':>8} {'std':>7} {'argmax_a Q':>10} {'Q gain':>7} "
          f"{'Q(mean)':>9}")
    for r in table(setup, obs, mask):
        print(f"{r['delta']:>9.2f} {r['mean']:>8.4f} {r['std']:>7.4f} {r['best']:>10.4f} "
              f"{r['gain']:>7.2f} {r['q_mean']:>9.2f}")
    for path in a.policies:
        eq = equilibrium(torque_mean(load_controller(path, obs.shape[0]).act_batch, mask), obs)
        print(f"{path}: cruise equilibrium v - v_set = {eq:+.2f} m/s", flush=True)
        if a.what_if and np.isfinite(eq):
            v0, v1 = what_if(path, eq, a.scenario)
            print(f"  validation {a.scenario}: return / MPG / gap {v0.episode_return:.1f} / "
                  f"{v0.mpg:.2f} / {v0.mean_inrange_gap_m:.0f} m as is, {v1.episode_return:.1f}"
                  f" / {v1.mpg:.2f} / {v1.mean_inrange_gap_m:.0f} m centred on v_set",
                  flush=True)


if __name__ == "__main__":
    main()
