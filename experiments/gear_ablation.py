"""How much of an HMPO policy's MPG gap to the PID is its gear choice?

Drives the eval scenarios (9 t, ECBF filter) three ways: the policy as trained (its own gear
head), the policy's torque with the PID's fuel-optimal gear logic instead of its gear head,
and the PID. Also prints the gear head's probabilities at a steady 25 m/s cruise out of range
(a collapsed head says "hold" with probability ~1 in every gear), and how the policy and the PID
cruise when started at v_set, out of range, in each gear (what the critic can learn about a
gear depends on how well the torque head regulates speed in it), and, as a probe, the policy
told it is always in its best-regulated cruise gear while the PID's logic picks the gears. Run:

    python experiments/gear_ablation.py [CHECKPOINT]    (default: the shipped rl-ecbf policy)
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from safeacc.agents.policy import HMPOController, load_controller
from safeacc.controllers.pid import PIDController
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.core import OBS_KEYS
from safeacc.evaluate import policy_env_kwargs
from safeacc.pretrained import default_checkpoint
from safeacc.rollout import run_episode
from safeacc.safety import SafetyFilter


class PolicyTorqueOptimalGear:
    """The policy's torque; the gear the PID's logic picks for that torque (fuel-optimal valid
    gear, one step per agent period, with its shift penalty and dwell)."""

    def __init__(self, policy: HMPOController, env: Any) -> None:
        self.policy, self.env = policy, env.unwrapped
        self.pid = PIDController(self.env)

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        self.pid.reset(obs, info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        a = self.policy.act(obs, info)
        s = self.env.decode_observation(obs)
        tm = self.env.truck
        torque = self.env.action_to_torque(float(a[0]))
        accel = float(tm.acceleration(s["v_host"], s["gear"], s["mass"], s["grade"], torque))
        target, _ = self.pid.choose_gear(s["v_host"], s["gear"], s["mass"], s["grade"], accel)
        step = int(np.sign(target - s["gear"]))
        self.pid.since_shift = 0.0 if step else self.pid.since_shift + self.pid.dt
        self.pid.last_shift = step or self.pid.last_shift
        return np.array([a[0], float(step)], dtype=np.float32)


GEAR_OBS = OBS_KEYS.index("gear")


class GearInputFixed:
    """The policy, told it is always in `gear` (its best-regulated cruise gear): a probe of
    how much its torque head's dependence on the gear input costs, not a controller to use."""

    def __init__(self, policy: HMPOController, gear: int) -> None:
        env = TruckACCEnv("highway-eval")  # the env's own scaling of the gear observation
        env.reset(seed=0)
        env.core.gear[:] = gear
        self.policy, self.gear_obs = policy, float(env.core.observe()[0, GEAR_OBS])

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Stateless."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        o = np.array(obs, dtype=np.float32)
        o[GEAR_OBS] = self.gear_obs
        return self.policy.act(o, info)


def cruise_gear_probabilities(policy: HMPOController) -> dict[int, np.ndarray]:
    """p(down, hold, up) of the gear head at 25 m/s, out of sensor range, 9 t, gears 7-10."""
    env = TruckACCEnv("highway-eval")
    out = {}
    for gear in (7, 8, 9, 10):
        env.reset(seed=0)
        env.core.v[:] = 25.0
        env.core.gear[:] = gear
        obs = env.core.observe()
        with torch.no_grad():
            _, _, logits = policy.actor(torch.as_tensor(obs))
        out[gear] = torch.softmax(logits, -1)[0].numpy()
    return out


def cruise_from_gear(controller: Any, scenario: str, v0: float, gear: int,
                     steps: int = 100, settle: int = 20,
                     env_kw: dict[str, Any] | None = None) -> dict[str, float]:
    """Start at speed v0 in `gear`, out of sensor range (9 t), and let `controller` drive
    `steps` agent steps: settled speed, final gear, fuel rate and reward per step after
    `settle` steps."""
    env = TruckACCEnv(scenario, mass_kg=9000.0, **(env_kw or {}))
    obs, info = env.reset(seed=0)
    env.core.v[:] = v0
    env.core.gear[:] = gear
    obs = env.core.observe()[0]
    controller.reset(obs, info)
    rewards, fuel = [], []
    for _ in range(steps):
        obs, r, _, _, info = env.step(np.asarray(controller.act(obs, info), np.float32))
        rewards.append(r)
        fuel.append(float(info["fuel_rate_g_s"]))
    return {"v": float(info["v_host"]), "gear": int(info["gear"]),
            "fuel": float(np.mean(fuel[settle:])), "reward": float(np.mean(rewards[settle:]))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", nargs="?", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    path = args.checkpoint or default_checkpoint("rl-ecbf")
    policy = load_controller(path)
    # every env here takes the action map the policy was trained with (the PID's torque is
    # mapped through whichever the env has)
    env_kw = policy_env_kwargs(path)
    print(f"{path}")
    for gear, prob in cruise_gear_probabilities(policy).items():
        print(f"  cruise 25 m/s in gear {gear:2d}: p(down, hold, up) = "
              + ", ".join(f"{x:.3f}" for x in prob))
    print("cruise started at v_set in gear g, out of range, 9 t (after 10 s: speed m/s, gear,"
          " fuel g/s, reward per step):")
    cruises = (("highway-eval", 25.0, (7, 8, 9, 10)), ("urban-eval", 15.0, (6, 7, 8, 9)))
    best_gear = {}
    for sc, v0, gears in cruises:
        best = -np.inf
        for gear in gears:
            cells = []
            for name, ctrl in (("policy", policy), ("PID", PIDController(TruckACCEnv(sc)))):
                c = cruise_from_gear(ctrl, sc, v0, gear, env_kw=env_kw)
                cells.append(f"{name} {c['v']:5.2f} m/s g{c['gear']:<2d} {c['fuel']:5.2f} g/s "
                             f"{c['reward']:.3f}")
                if name == "policy" and c["reward"] > best:
                    best, best_gear[sc] = c["reward"], gear
            print(f"  {sc:13s} v_set {v0:4.1f} gear {gear:2d}: " + " | ".join(cells))
    print(f"{'scenario':13s} {'controller':40s} {'MPG':>6s} {'Z_ir m':>7s} {'return':>7s} "
          f"{'shifts':>6s} {'overrides':>9s}")
    for sc in ("highway-eval", "urban-eval"):
        fixed = f"policy told gear {best_gear[sc]} + PID gears"
        for name in ("policy", "policy torque + PID gears", fixed, "PID"):
            env = TruckACCEnv(sc, **env_kw)
            if name != "PID":  # the PID runs unfiltered, as in Table 2
                env = SafetyFilter(env)
            ctrl: Any = {
                "policy": policy, "PID": PIDController(env.unwrapped),
                "policy torque + PID gears": PolicyTorqueOptimalGear(policy, env),
                fixed: PolicyTorqueOptimalGear(GearInputFixed(policy, best_gear[sc]), env),
            }[name]
            s, _ = run_episode(env, ctrl, seed=0)
            print(f"{sc:13s} {name:40s} {s['mpg']:6.2f} {s['mean_inrange_gap_m']:7.0f} "
                  f"{s['episode_return']:7.0f} {s['shifts']:6d} {s['gear_overrides']:9d}")


if __name__ == "__main__":
    main()
