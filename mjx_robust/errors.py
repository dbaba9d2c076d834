"""The package's exceptions: one root, a few precise kinds.

Every error raised on purpose by mjx_robust derives from :class:`MjxRobustError`,
so callers can catch the library's complaints without catching everything else.
"""

from __future__ import annotations

__all__ = [
    "MjxRobustError",
    "ConfigError",
    "ProblemError",
    "ScenarioError",
    "RunDirError",
    "CaseDataError",
    "RunFolderWarning",
]


class MjxRobustError(Exception):
    """Root of every exception mjx_robust raises deliberately."""


class ConfigError(MjxRobustError, ValueError):
    """A configuration value is unknown, of the wrong type, or out of range."""


class ProblemError(MjxRobustError, ValueError):
    """A user-defined problem (cost, priors) does not satisfy the contract."""


class ScenarioError(MjxRobustError, KeyError):
    """An unknown scenario name, or a scenario that cannot be built."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class RunDirError(MjxRobustError, OSError):
    """A run folder is missing, unreadable or inconsistent."""


class CaseDataError(MjxRobustError, ValueError):
    """Malformed power-system case data (missing bus, no slack, islands...)."""


class RunFolderWarning(UserWarning):
    """Something a user should know about a run folder that does not stop the command (e.g. a run
    resumed on another number of devices); ``mjx-robust`` prints it as one line."""
