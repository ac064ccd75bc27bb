"""Learning agents: hybrid MPO (continuous torque + discrete gear change), its replay, its
checkpoints and the deterministic policy it ships as. Depends on nothing of the env but the
sizes of its spaces."""

from safeacc.agents.config import HMPOConfig
from safeacc.agents.hmpo import HMPOLearner
from safeacc.agents.policy import HMPOController, load_controller
from safeacc.agents.replay import SequenceReplay

__all__ = ["HMPOConfig", "HMPOController", "HMPOLearner", "SequenceReplay", "load_controller"]
