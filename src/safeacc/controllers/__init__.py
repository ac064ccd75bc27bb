"""Controllers that drive `TruckACCEnv` through the same Box(2) action an RL agent uses."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Controller(Protocol):
    """Anything that maps an observation (and the env's last info) to a Box(2) action."""

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Called after `env.reset`, before the first `act`."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Return the action in [-1, 1]^2: (torque, gear change)."""
