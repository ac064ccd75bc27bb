"""Gymnasium environments; importing this module registers `safeacc/TruckACC-v0`."""

import gymnasium as gym

from safeacc.envs.acc import SCENARIOS, Scenario, TruckACCEnv, get_scenario

__all__ = ["SCENARIOS", "Scenario", "TruckACCEnv", "get_scenario"]

if "safeacc/TruckACC-v0" not in gym.registry:
    gym.register(id="safeacc/TruckACC-v0", entry_point="safeacc.envs.acc:TruckACCEnv")
