"""Jerk-limited joint trajectories from ruckig, sampled at the control rate.

``plan_joint_trajectory`` moves all joints from a start state (position, optional velocity,
zero acceleration) to a goal at rest, time-synchronised so that every joint arrives together,
with velocity, acceleration and jerk limits per joint. Ruckig's offline ``calculate`` gives the
whole trajectory at once; it is sampled every control period with ``at_time``. The sample count
is the duration rounded up to whole periods; past its end a ruckig trajectory rests at the goal,
so the last sample is the goal itself, at rest. (Ruckig's ``DurationDiscretization.Discrete``
would round the duration instead, but it fails on some small moves: "error in step 1".)

Community ruckig has no intermediate waypoints (that is Ruckig Pro), so
``plan_through_waypoints`` chains one rest-to-rest segment per waypoint: the arm stops at every
waypoint. Units: radians, rad/s, rad/s², rad/s³, seconds.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import ruckig

POSITION_SLACK = 1e-9  # rad: start/goal this far past a limit is rounding, not an error
# Ruckig 0.19 finds no profile for some moves that sit exactly on a profile boundary (e.g. a
# rest-to-rest move of 2·a³/j², which reaches the acceleration limit at one instant: "error in
# step 1"). Such a plan is retried with acceleration and jerk limits tightened by these factors;
# the limits only get stricter, so the result still respects the requested ones.
LIMIT_RETRY_SCALES = (1.0, 1.0 - 1e-6, 1.0 - 1e-4, 1.0 - 1e-2)


def _joint_array(values: np.ndarray | Sequence[float], what: str) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be a non-empty 1-D array of finite numbers, got {array!r}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits for planning, all arrays of the same length J (joint order)."""

    velocity: np.ndarray  # rad/s, > 0: the robot description's velocity limits
    acceleration: np.ndarray  # rad/s², > 0
    jerk: np.ndarray  # rad/s³, > 0: what keeps the motion smooth for the position actuators
    lower: np.ndarray | None = None  # rad, position limits; None = unbounded
    upper: np.ndarray | None = None  # rad
    joint_names: tuple[str, ...] = field(default=())  # names used in error messages

    def __post_init__(self) -> None:
        for name in ("velocity", "acceleration", "jerk"):
            array = _joint_array(getattr(self, name), name)
            if np.any(array <= 0):
                bad = {self.name_of(i): float(v) for i, v in enumerate(array) if v <= 0}
                raise ValueError(f"{name} limits must be positive, got {bad}")
            object.__setattr__(self, name, array)
        count = self.velocity.size
        if self.acceleration.size != count or self.jerk.size != count:
            raise ValueError(
                f"velocity, acceleration and jerk need one value per joint, got sizes "
                f"{count}, {self.acceleration.size}, {self.jerk.size}"
            )
        if (self.lower is None) != (self.upper is None):
            raise ValueError("give both lower and upper position limits, or neither")
        if self.lower is not None and self.upper is not None:
            lower = _joint_array(self.lower, "lower")
            upper = _joint_array(self.upper, "upper")
            if lower.size != count or upper.size != count:
                raise ValueError(
                    f"lower/upper need {count} values, got {lower.size} and {upper.size}"
                )
            if np.any(lower >= upper):
                bad = [self.name_of(i) for i in np.flatnonzero(lower >= upper)]
                raise ValueError(f"lower limit must be below upper limit for joints {bad}")
            object.__setattr__(self, "lower", lower)
            object.__setattr__(self, "upper", upper)
        if self.joint_names and len(self.joint_names) != count:
            raise ValueError(f"joint_names has {len(self.joint_names)} names for {count} joints")
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    @property
    def dof(self) -> int:
        """Number of joints J."""
        return int(self.velocity.size)

    def name_of(self, index: int) -> str:
        """The joint's name, or ``joint <index>`` when the limits carry no names."""
        return self.joint_names[index] if self.joint_names else f"joint {index}"

    def check_position(self, q: np.ndarray, what: str) -> None:
        """Raise ``ValueError`` naming the first joint of ``q`` outside the position limits."""
        if self.lower is None or self.upper is None:
            return
        for i, value in enumerate(q):
            lo, hi = self.lower[i], self.upper[i]
            if not lo - POSITION_SLACK <= value <= hi + POSITION_SLACK:
                raise ValueError(
                    f"{what}: {self.name_of(i)} = {value:.6g} rad is outside its limits "
                    f"[{lo:.6g}, {hi:.6g}]"
                )


@dataclass(frozen=True)
class JointTrajectory:
    """A trajectory sampled every control period: N samples of J joints."""

    times: np.ndarray  # (N,) seconds from the start, 0, dt, 2·dt, …
    positions: np.ndarray  # (N, J) rad
    velocities: np.ndarray  # (N, J) rad/s
    accelerations: np.ndarray  # (N, J) rad/s²
    control_rate_hz: float  # samples per second

    @property
    def duration(self) -> float:
        """Seconds from the first sample to the last."""
        return float(self.times[-1])


def _state(values: np.ndarray | Sequence[float] | None, dof: int, what: str) -> np.ndarray:
    if values is None:
        return np.zeros(dof)
    array = _joint_array(values, what)
    if array.size != dof:
        raise ValueError(f"{what} has {array.size} values for {dof} joints")
    return array


def plan_joint_trajectory(
    q_start: np.ndarray | Sequence[float],
    q_goal: np.ndarray | Sequence[float],
    limits: JointLimits,
    *,
    control_rate_hz: float = 200.0,
    v_start: np.ndarray | Sequence[float] | None = None,
) -> JointTrajectory:
    """Time-optimal jerk-limited motion from ``q_start`` (moving at ``v_start``) to rest at
    ``q_goal``, sampled at ``control_rate_hz``; raises ``ValueError`` naming a joint whose start
    or goal lies outside ``limits``."""
    if not control_rate_hz > 0:
        raise ValueError(f"control_rate_hz must be positive, got {control_rate_hz}")
    dof = limits.dof
    start = _state(q_start, dof, "q_start")
    goal = _state(q_goal, dof, "q_goal")
    velocity = _state(v_start, dof, "v_start")
    limits.check_position(start, "q_start")
    limits.check_position(goal, "q_goal")
    dt = 1.0 / control_rate_hz

    planner = ruckig.Ruckig(dof)
    request = ruckig.InputParameter(dof)
    request.current_position = start.tolist()
    request.current_velocity = velocity.tolist()
    request.current_acceleration = [0.0] * dof
    request.target_position = goal.tolist()
    request.target_velocity = [0.0] * dof
    request.target_acceleration = [0.0] * dof
    request.max_velocity = limits.velocity.tolist()
    request.max_acceleration = limits.acceleration.tolist()
    request.max_jerk = limits.jerk.tolist()
    plan = ruckig.Trajectory(dof)
    failure = ""
    for scale in LIMIT_RETRY_SCALES:
        request.max_acceleration = (limits.acceleration * scale).tolist()
        request.max_jerk = (limits.jerk * scale).tolist()
        try:
            result = planner.calculate(request, plan)
        except ruckig.RuckigError as error:
            failure = str(error)
            continue
        if result in (ruckig.Result.Working, ruckig.Result.Finished):
            break
        failure = str(result)
    else:
        raise ValueError(f"ruckig could not plan from {start} to {goal}: {failure}")

    steps = int(np.ceil(plan.duration / dt - 1e-9))  # whole periods, the last at or past the end
    times = np.arange(steps + 1) * dt
    samples = [plan.at_time(float(min(t, plan.duration))) for t in times]
    positions = np.array([s[0] for s in samples]).reshape(-1, dof)
    velocities = np.array([s[1] for s in samples]).reshape(-1, dof)
    accelerations = np.array([s[2] for s in samples]).reshape(-1, dof)
    # The last sample is the goal at rest by construction; remove ruckig's rounding there.
    positions[-1], velocities[-1], accelerations[-1] = goal, 0.0, 0.0
    for i, row in enumerate(positions):
        limits.check_position(row, f"trajectory sample {i} (overshoot from v_start)")
    return JointTrajectory(times, positions, velocities, accelerations, control_rate_hz)


def plan_through_waypoints(
    waypoints: Sequence[np.ndarray | Sequence[float]],
    limits: JointLimits,
    *,
    control_rate_hz: float = 200.0,
) -> JointTrajectory:
    """One trajectory through joint-space ``waypoints`` (the first is the start), stopping at
    each; segments are planned with ``plan_joint_trajectory`` and joined on one time axis."""
    if len(waypoints) < 2:
        raise ValueError(f"need a start and at least one more waypoint, got {len(waypoints)}")
    segments = [
        plan_joint_trajectory(a, b, limits, control_rate_hz=control_rate_hz)
        for a, b in itertools.pairwise(waypoints)
    ]
    times, positions, velocities, accelerations = [], [], [], []
    offset = 0.0
    for index, segment in enumerate(segments):
        first = 0 if index == 0 else 1  # a segment's first sample is the previous one's last
        times.append(segment.times[first:] + offset)
        positions.append(segment.positions[first:])
        velocities.append(segment.velocities[first:])
        accelerations.append(segment.accelerations[first:])
        offset += segment.duration
    # Re-derive the time axis from the sample count so that rounding does not accumulate.
    count = sum(len(t) for t in times)
    return JointTrajectory(
        np.arange(count) / control_rate_hz,
        np.concatenate(positions),
        np.concatenate(velocities),
        np.concatenate(accelerations),
        control_rate_hz,
    )
