"""``meta/stats.json``: per-feature statistics, the normalisation LeRobot's policies read.

As LeRobot computes them: per episode, then combined weighted by frame count (exact for
min, max, mean, std and count; the quantiles q01, q10, q50, q90, q99 are the count-weighted
mean of the episodes', as LeRobot's ``aggregate_stats`` does). Shapes follow LeRobot: a vector
feature's statistics have its shape; RGB images are per channel in [0, 1], shape (3, 1, 1);
depth and segmentation images are over all pixels, shape (1, 1), so that the file stays small.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)


@dataclass(frozen=True, eq=False)
class FeatureStats:
    minimum: np.ndarray
    maximum: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: int  # frames
    quantiles: dict[str, np.ndarray]  # QUANTILE_KEYS → array

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {
            "min": self.minimum.tolist(),
            "max": self.maximum.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "count": [self.count],
        }
        out.update({k: v.tolist() for k, v in self.quantiles.items()})
        return out


def episode_stats(values: np.ndarray, kind: str) -> FeatureStats:
    """Statistics of one episode's (N, ...) values; ``kind`` is "vector" (reduce over frames),
    "rgb" (N, H, W, 3 uint8 → per channel in [0, 1]) or "image" (N, H, W → over all pixels)."""
    data = np.asarray(values, dtype=np.float64)
    if kind == "rgb":
        data = data.reshape(-1, 3) / 255.0  # (N·H·W, 3)
        shape: tuple[int, ...] = (3, 1, 1)
    elif kind == "image":
        data = data.reshape(-1, 1)  # (N·H·W, 1)
        shape = (1, 1)
    elif kind == "vector":
        shape = data.shape[1:] or (1,)
        data = data.reshape(len(data), -1)  # (N, D)
    else:
        raise ValueError(f"unknown statistics kind {kind!r}")
    quantiles = np.quantile(data, QUANTILES, axis=0)  # (Q, D)
    return FeatureStats(
        minimum=data.min(axis=0).reshape(shape),
        maximum=data.max(axis=0).reshape(shape),
        mean=data.mean(axis=0).reshape(shape),
        std=data.std(axis=0).reshape(shape),
        count=len(values),
        quantiles={k: q.reshape(shape) for k, q in zip(QUANTILE_KEYS, quantiles, strict=True)},
    )


def combine(parts: Sequence[FeatureStats]) -> FeatureStats:
    """The statistics of several episodes together (weighted by their frame counts)."""
    weights = np.array([p.count for p in parts], dtype=np.float64)
    total = weights.sum()

    def weighted(arrays: list[np.ndarray]) -> np.ndarray:
        return np.tensordot(weights, np.stack(arrays), axes=1) / total

    mean = weighted([p.mean for p in parts])
    # E[x²] per part is var + mean²; the combined variance is E[x²] − mean².
    second = weighted([p.std**2 + p.mean**2 for p in parts])
    return FeatureStats(
        minimum=np.min(np.stack([p.minimum for p in parts]), axis=0),
        maximum=np.max(np.stack([p.maximum for p in parts]), axis=0),
        mean=mean,
        std=np.sqrt(np.maximum(second - mean**2, 0.0)),
        count=int(total),
        quantiles={k: weighted([p.quantiles[k] for p in parts]) for k in QUANTILE_KEYS},
    )
