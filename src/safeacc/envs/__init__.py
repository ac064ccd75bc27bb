"""Gymnasium environments; importing this module registers `safeacc/TruckACC-v0`."""

import gymnasium as gym

from safeacc.envs.acc import SCENARIOS, ACCBatch, Scenario, TruckACCEnv, get_scenario
from safeacc.envs.vector import TruckACCVecEnv

__all__ = ["SCENARIOS", "ACCBatch", "Scenario", "TruckACCEnv", "TruckACCVecEnv", "get_scenario"]

if "safeacc/TruckACC-v0" not in gym.registry:
    gym.register(id="safeacc/TruckACC-v0", entry_point="safeacc.envs.acc:TruckACCEnv",
                 vector_entry_point="safeacc.envs.vector:TruckACCVecEnv")
