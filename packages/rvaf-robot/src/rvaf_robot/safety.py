"""Safety limits enforced on the arm's side of the bridge, whatever the controller sends.

* joint positions within the description's limits (minus a margin) at every sample;
* joint velocities within the limits, both as sent and as implied by consecutive samples;
* the tool inside a workspace box (base frame) at every sample: a trajectory that leaves it is
  refused with ``WorkspaceError``, never clamped;
* a trajectory must start where the arm is.

The watchdog and the e-stop are the arm server's (``rvaf_robot.arm.server``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.trajectory import JointLimits


class SafetyError(ValueError):
    """A command the arm refuses to execute."""


class JointLimitError(SafetyError):
    """A joint position or velocity outside its limits."""


class WorkspaceError(SafetyError):
    """A tool pose outside the workspace box."""


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box in the base frame, metres."""

    lower: tuple[float, float, float] = (-0.15, -0.6, -0.02)
    upper: tuple[float, float, float] = (0.85, 0.6, 0.8)

    def __post_init__(self) -> None:
        lower, upper = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lower.shape != (3,) or upper.shape != (3,) or not np.all(lower < upper):
            raise ValueError(
                f"workspace box needs lower < upper per axis: {self.lower}, {self.upper}"
            )

    def contains(self, position: np.ndarray) -> bool:
        p = np.asarray(position, float)
        return bool(np.all(p >= self.lower) and np.all(p <= self.upper))

    def check(self, position: np.ndarray, what: str) -> None:
        if not self.contains(position):
            p = np.round(np.asarray(position, float), 4).tolist()
            raise WorkspaceError(
                f"{what}: tool position {p} m is outside the workspace box "
                f"{list(self.lower)} … {list(self.upper)} m (base frame); refused"
            )


@dataclass(frozen=True)
class SafetyConfig:
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    position_margin: float = 0.01  # rad kept free of each joint limit
    velocity_tolerance: float = 1.05  # ×limit allowed for rounding in a sampled trajectory
    start_tolerance: float = 0.02  # rad between the arm and a trajectory's first sample
    watchdog_timeout: float = 0.1  # s without the controller's heartbeat before stopping
    command_liveness: float = 1.0  # s: a command is refused if the controller was silent longer
    max_speed_fraction: float = 1.0  # of the description's velocity limits

    def __post_init__(self) -> None:
        if not 0 < self.max_speed_fraction <= 1:
            raise ValueError(f"max_speed_fraction must be in (0, 1], got {self.max_speed_fraction}")
        for name in ("position_margin", "start_tolerance", "watchdog_timeout", "command_liveness"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if self.watchdog_timeout == 0:
            raise ValueError("watchdog_timeout must be positive")


def check_trajectory(
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    current: np.ndarray,
    limits: JointLimits,
    kinematics: ArmKinematics,
    config: SafetyConfig,
) -> None:
    """Raise a ``SafetyError`` subclass naming the first violation; return if all is safe."""
    dof = limits.dof
    if positions.ndim != 2 or positions.shape[1] != dof:
        raise SafetyError(f"trajectory has {positions.shape} positions for a {dof}-joint arm")
    start_gap = np.abs(positions[0] - current)
    if np.any(start_gap > config.start_tolerance):
        joint = int(np.argmax(start_gap))
        raise SafetyError(
            f"trajectory starts {start_gap[joint]:.3f} rad from the arm at joint "
            f"{limits.name_of(joint)} (at most {config.start_tolerance} rad); refused"
        )
    lower = limits.lower + config.position_margin
    upper = limits.upper - config.position_margin
    outside = (positions < lower) | (positions > upper)
    if np.any(outside):
        sample, joint = map(int, np.argwhere(outside)[0])
        raise JointLimitError(
            f"sample {sample}: {limits.name_of(joint)} = {positions[sample, joint]:.4f} rad is "
            f"outside [{lower[joint]:.4f}, {upper[joint]:.4f}] (limits less the margin)"
        )
    v_max = limits.velocity * config.max_speed_fraction * config.velocity_tolerance
    implied = np.abs(np.diff(positions, axis=0)) / np.diff(times)[:, None]
    for name, values in (("commanded", np.abs(velocities)), ("implied", implied)):
        over = values > v_max
        if np.any(over):
            sample, joint = map(int, np.argwhere(over)[0])
            raise JointLimitError(
                f"sample {sample}: {name} velocity of {limits.name_of(joint)} is "
                f"{values[sample, joint]:.3f} rad/s, over its limit {v_max[joint]:.3f}"
            )
    # The tool at every sample (a straight line in joint space can still swing out of the box).
    for sample, q in enumerate(positions):
        config.workspace.check(kinematics.forward(q)[:3, 3], f"sample {sample}")
