"""Matching each camera frame with the state sample nearest in time.

The cameras run at 20 Hz and the arm streams its state at 200 Hz, each stamped with its own
capture time (seconds since the epoch, one clock: the hosts are expected to be NTP-synced).
A frame keeps the state sample nearest its capture time when the gap is within a bound; frames
without one are dropped and counted, never paired with a stale state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Alignment:
    state_index: np.ndarray  # (F,) index of the nearest state sample of each frame, −1 = none
    gap: np.ndarray  # (F,) seconds between the frame and that sample (inf when none)

    @property
    def kept(self) -> np.ndarray:
        return self.state_index >= 0

    @property
    def dropped(self) -> int:
        return int(np.count_nonzero(~self.kept))


def nearest_samples(frame_times: np.ndarray, sample_times: np.ndarray, max_gap: float) -> Alignment:
    """For every frame time, the nearest sample time within ``max_gap`` seconds."""
    frames = np.asarray(frame_times, dtype=np.float64)
    samples = np.asarray(sample_times, dtype=np.float64)
    if not max_gap >= 0:
        raise ValueError(f"max_gap must be ≥ 0 seconds, got {max_gap}")
    if samples.ndim != 1 or frames.ndim != 1:
        raise ValueError("frame and sample times must be 1-D")
    if samples.size and np.any(np.diff(samples) < 0):
        raise ValueError("sample times must be non-decreasing (sort the state stream first)")
    index = np.full(frames.shape, -1, dtype=np.int64)
    gap = np.full(frames.shape, np.inf)
    if samples.size == 0:
        return Alignment(index, gap)
    right = np.clip(np.searchsorted(samples, frames), 1, samples.size - 1)
    left = right - 1
    if samples.size == 1:
        left = right = np.zeros_like(right)
    left_gap = np.abs(frames - samples[left])
    right_gap = np.abs(samples[right] - frames)
    nearest = np.where(right_gap < left_gap, right, left)
    nearest_gap = np.minimum(left_gap, right_gap)
    ok = nearest_gap <= max_gap
    index[ok] = nearest[ok]
    gap[ok] = nearest_gap[ok]
    return Alignment(index, gap)
