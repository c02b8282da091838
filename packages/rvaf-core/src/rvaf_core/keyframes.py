"""Keyframe extraction: the heuristic of PerAct that RVT and RVT-2 train on.

A demonstration is a dense stream of frames, but the policy learns only the few frames where
something happens: the gripper opens or closes, or the arm comes to rest at a waypoint. The
heuristic was introduced with C2F-ARM (James et al., CVPR 2022; ``arm/demo_loading_utils.py``
in stepjam/ARM), reused by PerAct (Shridhar et al., CoRL 2022; ``_keypoint_discovery`` and
``_is_stopped``) and by RVT / RVT-2 unchanged. See §4 of the project's reference notes.

A frame ``i > 0`` is a keyframe when

- the gripper open state differs between frames ``i - 1`` and ``i``;
- ``i`` is the last frame; or
- the arm has stopped at ``i``: every joint velocity is within ``velocity_threshold`` of zero
  (inclusive), the gripper open state is the same over frames ``i - 2 … i + 1``, ``i`` is not the
  second-to-last frame, and more than ``stop_buffer`` frames have passed since the previous stop
  (with the default of 4, stops at frames 10 and 15 both count, stops at 10 and 14 only once).

When the last two keyframes are adjacent frames the earlier one is dropped, so the final
action is not preceded by an action one frame before it. A stop is never adjacent to the last
frame, so in practice this drops a gripper change at the second-to-last frame.

Deviations from the reference, each deliberate:

- PerAct indexes ``demo[i - 2]`` and ``demo[i - 1]`` at ``i = 0`` and ``i = 1``, which wraps to
  the *end* of the episode. Here the gripper window is clipped to the frames that exist. As in
  the reference, a stop found at frame 0 (an arm at rest when recording starts) is not a
  keyframe but does start the stop buffer, so the first frames of a still arm do not become one.
- The reference never makes frame 0 a keyframe, so a one-frame episode has none. Here the last
  frame is always a keyframe, so a one-frame episode gives ``[0]``: every episode has a target.

One function serves simulated and real recordings alike (``rvaf_sim`` ``collect`` and the real
recorder both call :func:`extract_keyframes`), so both datasets are labelled by the same rule.

Rates: the function takes the velocities at the rate given and treats each row as one frame; it
neither resamples nor filters. ``velocity_threshold`` is in rad/s and so does not depend on the
rate, but ``stop_buffer`` counts frames, and the returned indices are indices of the rows passed
in. The heuristic was tuned on RLBench demonstrations recorded at 20 Hz. The real arm streams its
joint state at 200 Hz and the cameras run at 20 Hz (see ``docs/ARCHITECTURE.md``), so the real
recorder passes, for each 20 Hz frame it stores, the 200 Hz joint velocities nearest that frame's
capture time: the keyframe indices then index the stored frames and the 4-frame buffer keeps its
meaning of 0.2 s. Passing the raw 200 Hz stream instead gives indices into that stream, and a
buffer of 4 samples spans only 20 ms.

The gripper input is the open *state* (1 = open, 0 = closed, the project's action convention),
not the finger opening in metres that ``Observation`` stores: a caller with an opening converts it
(for example, open above half the maximum opening) before calling.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

__all__ = ["KeyframeConfig", "extract_keyframes"]

logger = logging.getLogger(__name__)

# Gripper states given as numbers are open at or above this value (1 = open, 0 = closed).
_GRIPPER_OPEN_THRESHOLD = 0.5


@dataclass(frozen=True)
class KeyframeConfig:
    """Parameters of the keyframe heuristic; the defaults are those of PerAct and RVT."""

    # rad/s. An arm whose every joint moves no faster than this counts as stopped; 0.1 is the
    # reference's value, tuned on RLBench demonstrations.
    velocity_threshold: float = 0.1
    # frames. After a stop, this many following frames cannot be stops, so one pause of the arm
    # yields one keyframe rather than one per frame of the pause (4 in the reference, at 20 Hz).
    stop_buffer: int = 4

    def __post_init__(self) -> None:
        threshold = self.velocity_threshold
        if isinstance(threshold, bool) or not isinstance(
            threshold, int | float | np.integer | np.floating
        ):
            raise ValueError(f"velocity_threshold must be a number (rad/s), got {threshold!r}")
        if not np.isfinite(threshold) or threshold < 0:
            raise ValueError(f"velocity_threshold must be finite and >= 0 rad/s, got {threshold!r}")
        buffer = self.stop_buffer
        if isinstance(buffer, bool) or not isinstance(buffer, int | np.integer):
            raise ValueError(f"stop_buffer must be an integer number of frames, got {buffer!r}")
        if buffer < 0:
            raise ValueError(f"stop_buffer must be >= 0 frames, got {buffer!r}")


def extract_keyframes(
    joint_velocities: np.ndarray,
    gripper_open: np.ndarray,
    config: KeyframeConfig = KeyframeConfig(),  # frozen, so one shared default is safe
) -> np.ndarray:
    """Return the keyframe indices of one episode: int64, sorted, unique, ending at ``T - 1``.

    Args:
        joint_velocities: (T, J) joint velocities in rad/s, one row per frame, finite.
        gripper_open: (T,) gripper open state per frame: bool, or numbers in [0, 1] that are
            open at or above 0.5 (1 = open, 0 = closed).
        config: the heuristic's thresholds.

    Raises:
        ValueError: on a shape, length, dtype or value that is not the one described above.
    """
    velocities = _checked_velocities(joint_velocities)
    is_open = _checked_gripper(gripper_open, num_frames=velocities.shape[0])
    num_frames = velocities.shape[0]
    last = num_frames - 1

    # (T,) True where every joint is within the threshold of zero; inclusive, as np.allclose
    # with atol in the reference.
    slow = np.all(np.abs(velocities) <= config.velocity_threshold, axis=1)
    # (T,) True where the gripper state differs from the previous frame's (never at frame 0).
    changed = np.zeros(num_frames, dtype=bool)
    changed[1:] = is_open[1:] != is_open[:-1]

    keyframes: list[int] = []
    # Frames left during which no stop may be found; counts down by one per frame.
    buffer_left = 0
    for i in range(num_frames):
        stopped = (
            buffer_left <= 0
            and bool(slow[i])
            # excludes the last two frames: the window needs frame i + 1, and a stop at the
            # second-to-last frame would always be dropped as adjacent to the last one
            and i < num_frames - 2
            # no change inside the window i-2 … i+1, clipped at frame 0 (see module docstring)
            and not changed[max(i - 1, 0) : i + 2].any()
        )
        buffer_left = config.stop_buffer if stopped else buffer_left - 1
        if i > 0 and (changed[i] or stopped or i == last):
            keyframes.append(i)

    if num_frames == 1:
        keyframes = [0]
    if len(keyframes) >= 2 and keyframes[-1] - keyframes[-2] == 1:
        del keyframes[-2]

    logger.debug("%d keyframes in %d frames: %s", len(keyframes), num_frames, keyframes)
    return np.asarray(keyframes, dtype=np.int64)


def _checked_velocities(joint_velocities: np.ndarray) -> np.ndarray:
    velocities = np.asarray(joint_velocities)
    if velocities.ndim != 2:
        raise ValueError(
            "joint_velocities must have shape (T, J) (frames, joints), "
            f"got {velocities.ndim} dimensions with shape {velocities.shape}"
        )
    if velocities.dtype == np.bool_ or not (
        np.issubdtype(velocities.dtype, np.integer) or np.issubdtype(velocities.dtype, np.floating)
    ):
        raise ValueError(
            f"joint_velocities must be real numbers in rad/s, got dtype {velocities.dtype}"
        )
    num_frames, num_joints = velocities.shape
    if num_frames == 0:
        raise ValueError(
            f"joint_velocities must hold at least one frame, got shape {velocities.shape}"
        )
    if num_joints == 0:
        raise ValueError(
            f"joint_velocities must hold at least one joint, got shape {velocities.shape}"
        )
    velocities = velocities.astype(np.float64, copy=False)
    finite = np.isfinite(velocities)
    if not finite.all():
        frame, joint = np.argwhere(~finite)[0]
        raise ValueError(
            "joint_velocities must be finite, got "
            f"{velocities[frame, joint]} at frame {frame}, joint {joint}"
        )
    return velocities


def _checked_gripper(gripper_open: np.ndarray, num_frames: int) -> np.ndarray:
    states = np.asarray(gripper_open)
    if states.ndim != 1:
        raise ValueError(
            "gripper_open must have shape (T,) (one state per frame), "
            f"got {states.ndim} dimensions with shape {states.shape}"
        )
    if states.shape[0] != num_frames:
        raise ValueError(
            f"gripper_open must have one state per frame of joint_velocities ({num_frames}), "
            f"got {states.shape[0]}"
        )
    if states.dtype == np.bool_:
        return states
    if not (np.issubdtype(states.dtype, np.integer) or np.issubdtype(states.dtype, np.floating)):
        raise ValueError(
            f"gripper_open must be bool or numbers in [0, 1], got dtype {states.dtype}"
        )
    values = states.astype(np.float64, copy=False)
    bad = ~(np.isfinite(values) & (values >= 0.0) & (values <= 1.0))
    if bad.any():
        frame = int(np.flatnonzero(bad)[0])
        raise ValueError(
            "gripper_open must be bool or numbers in [0, 1] (1 = open, 0 = closed), "
            f"got {values[frame]} at frame {frame}"
        )
    return values >= _GRIPPER_OPEN_THRESHOLD
