"""safeacc: safe reinforcement learning for truck adaptive cruise control."""

__version__ = "0.1.0"
