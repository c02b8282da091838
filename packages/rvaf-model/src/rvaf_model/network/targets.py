"""Training targets from keyframe actions, and actions back from predictions.

Rotation bins: extrinsic x-y-z Euler angles (docs/ARCHITECTURE.md), ``bins`` per axis of
360/bins degrees. Deviation from RVT-2: bin k is *centred* on k·res − 180° (RVT-2 starts bin 0
at −180°). A tool pointing straight down has an x angle of ±180°, exactly on RVT-2's wrap
boundary, so measurement noise flips its label between the first and the last bin; centring a
bin on ±180° gives both sides of the wrap one label.

Axes: b batch, v views, S view size.
"""

from __future__ import annotations

import numpy as np
import torch

from rvaf_core.geometry import (
    euler_xyz_to_matrix,
    matrix_to_euler_xyz,
    matrix_to_quat,
    quat_to_matrix,
)


def rotation_matrix_to_bins(rotation: np.ndarray, bins: int) -> np.ndarray:
    """(3, 3) rotation → (3,) int64 Euler-angle bins."""
    resolution = 360.0 / bins
    degrees = np.degrees(matrix_to_euler_xyz(rotation))  # [−180, 180)
    return (np.round((degrees + 180.0) / resolution).astype(np.int64)) % bins


def quaternion_to_bins(quaternion: np.ndarray, bins: int) -> np.ndarray:
    """(x, y, z, w) quaternion → (3,) int64 Euler-angle bins."""
    return rotation_matrix_to_bins(quat_to_matrix(quaternion), bins)


def bins_to_quaternion(rotation_bins: np.ndarray, bins: int) -> np.ndarray:
    """(3,) bins → (x, y, z, w) quaternion of the bins' centre angles."""
    resolution = 360.0 / bins
    radians = np.radians(np.asarray(rotation_bins, dtype=np.float64) * resolution - 180.0)
    return matrix_to_quat(euler_xyz_to_matrix(radians))


def gaussian_heatmaps(pixels: torch.Tensor, image_size: int, sigma: float) -> torch.Tensor:
    """Normalised Gaussian targets (b, v, S, S) around pixel coordinates (b, v, 2) = (col, row),
    cut to zero beyond 3σ (RVT-2). A point outside the image gets an all-zero target."""
    coords = torch.arange(image_size, device=pixels.device, dtype=pixels.dtype)
    dx = coords[None, None, None, :] - pixels[..., 0, None, None]  # (b, v, 1, S)
    dy = coords[None, None, :, None] - pixels[..., 1, None, None]  # (b, v, S, 1)
    squared = dx.square() + dy.square()  # (b, v, S, S)
    heat = torch.exp(-squared / (2 * sigma**2)) * (squared <= (3 * sigma) ** 2)
    return heat / heat.sum(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
