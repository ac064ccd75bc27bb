"""Gymnasium environments; importing this module registers `safeacc/TruckACC-v0`."""

import gymnasium as gym

from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.core import ACCBatch
from safeacc.envs.reward import Reward, make_reward
from safeacc.envs.scenarios import SCENARIOS, TRAINING_SCENARIOS, Scenario, get_scenario
from safeacc.envs.vector import TruckACCVecEnv

__all__ = ["SCENARIOS", "TRAINING_SCENARIOS", "ACCBatch", "Reward", "Scenario", "TruckACCEnv",
           "TruckACCVecEnv", "get_scenario", "make_reward"]

if "safeacc/TruckACC-v0" not in gym.registry:
    gym.register(id="safeacc/TruckACC-v0", entry_point="safeacc.envs.acc:TruckACCEnv",
                 vector_entry_point="safeacc.envs.vector:TruckACCVecEnv")
