"""Safety limits enforced on the arm's side of the bridge, whatever the controller sends.

* joint positions within the description's limits (minus a margin) at every sample;
* joint velocities within the limits, both as sent and as implied by consecutive samples;
* the tool inside a workspace box (base frame) at every sample: a trajectory that leaves it is
  refused with ``WorkspaceError``, never clamped;
* a trajectory must start where the arm is;
* a trajectory is at most ``max_trajectory_samples`` samples and ``max_trajectory_duration``
  seconds long, so that checking one takes milliseconds, whatever a controller sends;
* a gripper command stays within the gripper's own opening and force ranges.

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


class TrajectorySizeError(SafetyError):
    """A trajectory longer, in samples or seconds, than the arm node checks."""


class GripperLimitError(SafetyError):
    """A gripper opening or force outside the gripper's range."""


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
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ValueError(
                f"workspace box bounds must be finite metres (an infinite box checks nothing): "
                f"{self.lower}, {self.upper}"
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

    def check_all(self, positions: np.ndarray, what: str) -> None:
        """``check`` every row of (N, 3) ``positions``; the error names the first bad row."""
        p = np.asarray(positions, float)
        inside = np.all((p >= self.lower) & (p <= self.upper), axis=1)
        if not np.all(inside):
            first = int(np.argmin(inside))
            self.check(p[first], f"{what} {first}")


@dataclass(frozen=True)
class SafetyConfig:
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    position_margin: float = 0.01  # rad kept free of each joint limit
    velocity_tolerance: float = 1.05  # ×limit allowed for rounding in a sampled trajectory
    start_tolerance: float = 0.02  # rad between the arm and a trajectory's first sample
    watchdog_timeout: float = 0.1  # s without the controller's heartbeat before stopping
    command_liveness: float = 1.0  # s: a command is refused if the controller was silent longer
    max_speed_fraction: float = 1.0  # of the description's velocity limits
    # A keyframe-to-keyframe motion takes seconds; a minute at the 200 Hz control rate is far
    # more than any needs, and bounds what a check costs (about 10 ms for 12 001 samples).
    max_trajectory_duration: float = 60.0  # s from the first sample to the last
    max_trajectory_samples: int = 12_001  # 60 s at 200 Hz, both ends included
    # How long after it arrives a trajectory may still start (the client's ``expires_in`` is
    # used when it is shorter): a command the client has stopped waiting for must not run.
    command_expiry: float = 1.0  # s

    def __post_init__(self) -> None:
        if not 0 < self.max_speed_fraction <= 1:
            raise ValueError(f"max_speed_fraction must be in (0, 1], got {self.max_speed_fraction}")
        for name in ("position_margin", "start_tolerance", "watchdog_timeout", "command_liveness"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        for name in ("watchdog_timeout", "max_trajectory_duration", "command_expiry"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if isinstance(self.max_trajectory_samples, bool) or not (
            isinstance(self.max_trajectory_samples, int) and self.max_trajectory_samples >= 2
        ):
            raise ValueError(
                f"max_trajectory_samples must be an integer ≥ 2, got {self.max_trajectory_samples}"
            )


@dataclass(frozen=True)
class GripperRange:
    """What a gripper can be asked for: its description's opening and force ranges."""

    max_opening: float  # m between the fingers, fully open
    max_force: float  # N, the most it can squeeze with
    min_force: float = 0.0  # N; a force of 0 would not hold anything, so it must be exceeded

    def __post_init__(self) -> None:
        inf = float("inf")
        if not (0 < self.max_opening < inf and 0 <= self.min_force < self.max_force < inf):
            raise ValueError(
                f"a gripper range needs 0 < max_opening < inf and 0 ≤ min_force < max_force < "
                f"inf, got opening {self.max_opening} m, force {self.min_force}…{self.max_force} N"
            )

    def check(self, opening: float, force: float) -> None:
        """Raise ``GripperLimitError`` naming the value that is outside the range."""
        if not 0.0 <= opening <= self.max_opening:
            raise GripperLimitError(
                f"gripper opening {opening:.6g} m is outside [0, {self.max_opening:g}] m; refused"
            )
        if not self.min_force < force <= self.max_force:
            raise GripperLimitError(
                f"gripper force {force:.6g} N is outside ({self.min_force:g}, "
                f"{self.max_force:g}] N; refused"
            )


def check_trajectory(
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    current: np.ndarray,
    limits: JointLimits,
    kinematics: ArmKinematics,
    config: SafetyConfig,
) -> None:
    """Raise a ``SafetyError`` subclass naming the first violation; return if all is safe.

    Vectorised over the samples: a trajectory of ``config.max_trajectory_samples`` samples is
    checked in about 10 ms.
    """
    dof = limits.dof
    if positions.ndim != 2 or positions.shape[1] != dof:
        raise SafetyError(f"trajectory has {positions.shape} positions for a {dof}-joint arm")
    check_trajectory_size(len(times), float(times[-1]), config)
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
    config.workspace.check_all(kinematics.tool_positions(positions), "sample")


def check_trajectory_size(samples: int, duration: float, config: SafetyConfig) -> None:
    """Refuse (``TrajectorySizeError``) a trajectory longer than the node checks: cheap, so it
    runs before the arrays are even copied."""
    if samples > config.max_trajectory_samples:
        raise TrajectorySizeError(
            f"trajectory has {samples} samples; this arm takes at most "
            f"{config.max_trajectory_samples} (split the motion); refused"
        )
    if not duration <= config.max_trajectory_duration:
        raise TrajectorySizeError(
            f"trajectory lasts {duration:.6g} s; this arm takes at most "
            f"{config.max_trajectory_duration:g} s (split the motion); refused"
        )
