"""Learning agents: hybrid MPO (continuous torque + discrete gear change) and its replay."""

from safeacc.agents.hmpo import HMPOConfig, HMPOController, HMPOLearner, load_controller
from safeacc.agents.replay import SequenceReplay

__all__ = ["HMPOConfig", "HMPOController", "HMPOLearner", "SequenceReplay", "load_controller"]
