"""The gripper's working ranges in SI units, and the checks the driver applies to its inputs."""

from __future__ import annotations

import math
from numbers import Real

MIN_POSITION_M = 0.0  # fingers touching
MAX_POSITION_M = 0.085  # fully open: the gripper of this project opens 0–85 mm
MIN_FORCE_N = 1.0
MAX_FORCE_N = 250.0
MIN_SPEED_M_S = 0.001
MAX_SPEED_M_S = 0.150

DEFAULT_FORCE_N = 40.0
DEFAULT_SPEED_M_S = 0.05


def _check_in_range(name: str, value: object, low: float, high: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number in {unit}, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    if not low <= number <= high:
        raise ValueError(f"{name} must be within [{low:g}, {high:g}] {unit}, got {number:g}")
    return number


def check_position(position_m: object) -> float:
    """The finger opening in metres, as a float; ``ValueError`` outside 0–0.085 m or NaN."""
    return _check_in_range("position_m", position_m, MIN_POSITION_M, MAX_POSITION_M, "m")


def check_force(force_n: object) -> float:
    """The force limit in newtons, as a float; ``ValueError`` outside 1–250 N (negative) or NaN."""
    return _check_in_range("force_n", force_n, MIN_FORCE_N, MAX_FORCE_N, "N")


def check_speed(speed_m_s: object) -> float:
    """The finger speed in m/s, as a float; ``ValueError`` outside 0.001–0.15 m/s or NaN."""
    return _check_in_range("speed_m_s", speed_m_s, MIN_SPEED_M_S, MAX_SPEED_M_S, "m/s")


def check_timeout(name: str, seconds: object) -> float:
    """A positive, finite duration in seconds."""
    if isinstance(seconds, bool) or not isinstance(seconds, Real):
        raise TypeError(f"{name} must be a number of seconds, got {seconds!r}")
    number = float(seconds)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be a positive, finite number of seconds, got {number}")
    return number
