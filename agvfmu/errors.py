"""The exceptions agvfmu raises at its boundaries; each subclasses a built-in."""

from __future__ import annotations

__all__ = ["AgvfmuError", "BuildError", "ScenarioError", "CoSimulationError", "UnknownVariableError"]


class AgvfmuError(Exception):
    """Base of agvfmu's own errors."""


class BuildError(AgvfmuError, RuntimeError):
    """An FMU could not be built."""


class ScenarioError(AgvfmuError, ValueError):
    """A scenario file is missing, unreadable or holds a bad value."""


class CoSimulationError(AgvfmuError, RuntimeError):
    """An FMU call failed during co-simulation; carries the FMU's own log messages."""

    def __init__(self, message: str, log: list[str] | None = None) -> None:
        self.log = list(log or [])
        detail = "".join(f"\n  {line}" for line in self.log)
        super().__init__(message + (f"\nFMU log:{detail}" if detail else ""))


class UnknownVariableError(AgvfmuError, KeyError):
    """A parameter or variable name the FMU does not have."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""
