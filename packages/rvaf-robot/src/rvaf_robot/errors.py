"""Exceptions raised by the motion stack."""

from __future__ import annotations


class UnreachablePoseError(ValueError):
    """The inverse kinematics found no joint configuration within limits for a target pose.

    Carries the residual the solver got to, so that a caller can log or relax it.
    """

    def __init__(self, message: str, *, position_error: float, orientation_error: float) -> None:
        super().__init__(message)
        self.position_error = position_error  # metres, at the best configuration reached
        self.orientation_error = orientation_error  # radians, same configuration
