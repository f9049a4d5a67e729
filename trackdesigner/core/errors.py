"""One exception hierarchy for the whole package.

Every error subclasses :class:`TrackDesignerError` and also a builtin, so callers may catch
either (``except ValueError`` still works for bad input).
"""

from __future__ import annotations


class TrackDesignerError(Exception):
    """Base class of every error trackdesigner raises on purpose."""


class InvalidTrackError(TrackDesignerError, ValueError):
    """A track (or track file) is malformed.

    Attributes:
        path: Where in the document the problem is, e.g. ``gates[3].position[1]`` ("" = whole).
        reason: What is wrong there, in words.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}" if path else reason)


class InvalidTrajectoryError(TrackDesignerError, ValueError):
    """A trajectory document (JSON or CSV) is malformed.

    Attributes:
        path: Where in the document the problem is, e.g. ``coefficients[2][1][5]`` ("" = whole).
        reason: What is wrong there, in words.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}" if path else reason)


class InvalidVehicleError(TrackDesignerError, ValueError):
    """A vehicle parameter set is malformed (unknown or missing key, bad value)."""


class InvalidOptionError(TrackDesignerError, ValueError):
    """A planner or controller option is out of its range."""


class PlanningError(TrackDesignerError, RuntimeError):
    """The planner could not produce a trajectory (solver failure, ill-posed problem)."""
