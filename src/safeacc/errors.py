"""Exceptions with one-line messages that name what was wrong (the CLI prints them, exit 2)."""


class SafeACCError(Exception):
    """Base class: every error a user can cause by bad input."""


class CycleFormatError(SafeACCError, ValueError):
    """A drive-cycle CSV is malformed (the message names the file, the row and the problem)."""


class UnknownNameError(SafeACCError, KeyError):
    """A cycle, scenario, truck or controller name that does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one plain line
        return str(self.args[0]) if self.args else ""


class ConfigError(SafeACCError, ValueError):
    """A parameter outside its valid range (mass <= 0, NaN action, bad option...)."""


class CheckpointError(SafeACCError):
    """A checkpoint file that is missing, corrupted or not one of ours."""


class OutputPathError(SafeACCError):
    """An output file or directory that cannot be written (checked before computing)."""
