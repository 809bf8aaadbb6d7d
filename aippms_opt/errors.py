"""The library's exceptions.

Every exception is also a builtin (``ProblemError`` is a ``ValueError``), so callers that catch the
builtin keep working, and every message says what was wrong and what to do next.
"""

from __future__ import annotations

__all__ = [
    "AippmsError",
    "ProblemError",
    "BeliefError",
    "SolverError",
    "SolverNotAvailableError",
    "CapabilityError",
    "RecordError",
    "PlannerError",
    "SettingsError",
    "UsageError",
]


class AippmsError(Exception):
    """Base class of every error raised by aippms_opt."""


class ProblemError(AippmsError, ValueError):
    """A world, case or problem was built with invalid data (a value outside its allowed range)."""


class BeliefError(AippmsError, ValueError):
    """The GP belief was given invalid data (non-finite values, wrong shapes, negative noise)."""


class SolverError(AippmsError, RuntimeError):
    """A solver backend failed or returned an unusable result."""


class SolverNotAvailableError(SolverError, ImportError):
    """A solver backend was requested whose package is not installed, or whose name is unknown."""


class CapabilityError(SolverError, ValueError):
    """A problem needs a feature (e.g. box bounds) that the chosen backend does not have."""


class RecordError(AippmsError, ValueError):
    """An episode record is malformed (missing keys, wrong shapes, inconsistent budget)."""


class PlannerError(AippmsError, ValueError):
    """A planner was configured with invalid settings or asked to plan in an invalid state."""


class SettingsError(PlannerError, ProblemError):
    """A settings object (the optimiser's ``PTOSettings``, a planner's settings) was given a
    value outside its rule, an unknown name, or settings that do not go together.

    Both a :class:`PlannerError` and a :class:`ProblemError` (the errors planner and optimiser
    settings raised before they shared one validation), so callers catching either keep working.
    """


class UsageError(AippmsError, ValueError):
    """A command, an option or a file format was asked for in a way that cannot work (options
    that conflict, an unknown figure format, an animation without its writer)."""
