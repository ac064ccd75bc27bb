"""Training hybrid MPO on the truck ACC envs (`safeacc train`): settings, env spec, the loop,
progress log and the optional demonstration warm start."""

from safeacc.training.config import (
    PROFILES,
    RUNTIME_KEYS,
    SAFETY_MODES,
    LoopConfig,
    Profile,
    RunSettings,
)
from safeacc.training.envspec import EnvSpec
from safeacc.training.progress import CSV_COLUMNS, list_checkpoints
from safeacc.training.trainer import Trainer

__all__ = ["CSV_COLUMNS", "PROFILES", "RUNTIME_KEYS", "SAFETY_MODES", "EnvSpec", "LoopConfig",
           "Profile", "RunSettings", "Trainer", "list_checkpoints"]
