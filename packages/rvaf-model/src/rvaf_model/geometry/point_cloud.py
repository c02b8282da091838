"""Fuse an observation's RGB-D cameras into one coloured point cloud in the unit cube.

RVT-2 (NVlabs/RVT, reference notes §3) back-projects every camera into the world frame, crops
the cloud to the scene bounds and maps the bounds onto the cube [-1, 1]³, where the virtual
views are rendered (``rvaf_model.geometry.renderer``). This module does the same for an
``rvaf_core.Observation`` with any number of cameras, of any names (one camera works too).

The map is per axis: p_cube = 2·(p − min)/(max − min) − 1. RVT's RLBench bounds are 1 m on
every side, so the map is a uniform scale plus a shift. Bounds that are not equal-sided are
accepted, but the map is then anisotropic: distances, angles and the renderer's pixel size
differ per axis, and whoever chooses such bounds must expect a stretched image.

Axis legend: b batch, n points (per sample, N_max after padding).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from rvaf_core.cameras import backproject
from rvaf_core.types import Observation


def check_bounds(scene_bounds: object) -> np.ndarray:
    """``scene_bounds`` as a finite (6,) float64 array (x_min, y_min, z_min, x_max, y_max,
    z_max) with every max above its min; ``ValueError`` naming the bad value otherwise."""
    bounds = np.asarray(scene_bounds, dtype=np.float64)
    if bounds.shape != (6,) or not np.all(np.isfinite(bounds)):
        raise ValueError(
            "scene_bounds must be 6 finite numbers (x_min, y_min, z_min, x_max, y_max, z_max), "
            f"got {bounds.tolist()}"
        )
    if np.any(bounds[3:] <= bounds[:3]):
        raise ValueError(f"scene_bounds need max > min on every axis, got {bounds.tolist()}")
    return bounds


def bounds_inside(inner: object, outer: object, tolerance: float = 1e-9) -> bool:
    """Whether the box ``inner`` lies inside the box ``outer`` (both scene bounds, metres),
    faces within ``tolerance`` of each other counting as inside."""
    a, b = check_bounds(inner), check_bounds(outer)
    return bool(np.all(a[:3] >= b[:3] - tolerance) and np.all(a[3:] <= b[3:] + tolerance))


def _float_like(result: np.ndarray, points: np.ndarray) -> np.ndarray:
    # Keep a float32 cloud float32 (the model's dtype); anything else comes back float64.
    return result.astype(np.float32) if points.dtype == np.float32 else result


def base_to_cube(points: np.ndarray, scene_bounds: object) -> np.ndarray:
    """Base-frame points (…, 3) metres → cube coordinates (…, 3); the bounds map to [-1, 1]."""
    points = np.asarray(points)
    bounds = check_bounds(scene_bounds)
    low, high = bounds[:3], bounds[3:]
    cube = 2.0 * (points.astype(np.float64) - low) / (high - low) - 1.0
    return _float_like(cube, points)


def cube_to_base(points: np.ndarray, scene_bounds: object) -> np.ndarray:
    """Inverse of :func:`base_to_cube`: cube coordinates (…, 3) → base-frame metres (…, 3)."""
    points = np.asarray(points)
    bounds = check_bounds(scene_bounds)
    low, high = bounds[:3], bounds[3:]
    base = (points.astype(np.float64) + 1.0) / 2.0 * (high - low) + low
    return _float_like(base, points)


def fuse_observation(
    observation: Observation, scene_bounds: object
) -> tuple[np.ndarray, np.ndarray]:
    """Every camera's valid pixels, cropped to the bounds, in cube coordinates.

    Returns ``points`` (N, 3) float32 in [-1, 1]³ and ``colours`` (N, 3) float32 RGB in [0, 1],
    cameras in the order of ``observation.cameras``, pixels row-major within a camera. Depth 0
    (no reading) is dropped; NaN or negative depth raises ``DepthError`` (``backproject``).
    The crop keeps points on the bounds (inclusive), so they land on the cube's faces.
    """
    points, colours = fuse_observation_base(observation, scene_bounds)
    return cloud_to_cube(points, colours, scene_bounds)


def fuse_observation_base(
    observation: Observation, scene_bounds: object
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fuse_observation`'s points before the cube: (N, 3) float64 metres in the base
    frame and (N, 3) uint8 RGB, so that a caller that subsamples converts only what it keeps."""
    bounds = check_bounds(scene_bounds)
    low, high = bounds[:3], bounds[3:]
    all_points, all_colours = [], []
    for frame in observation.cameras.values():
        points, valid = backproject(frame.depth, frame.camera)  # (H, W, 3) metres, (H, W)
        # One mask per camera, reading and crop together, and one gather of the kept pixels
        # by their flat indices (the crop as three column comparisons: np.all over the last
        # axis, and boolean indexing of the (H, W, 3) arrays, are several times slower).
        keep = valid.copy()
        for axis in range(3):
            column = points[..., axis]
            keep &= (column >= low[axis]) & (column <= high[axis])
        kept = np.flatnonzero(keep)  # row-major pixel order, as points[keep]
        all_points.append(np.take(points.reshape(-1, 3), kept, axis=0))  # (n, 3)
        all_colours.append(np.take(frame.rgb.reshape(-1, 3), kept, axis=0))  # (n, 3) uint8
    return np.concatenate(all_points, axis=0), np.concatenate(all_colours, axis=0)


def cloud_to_cube(
    points: np.ndarray, colours: np.ndarray, scene_bounds: object
) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame points (N, 3) metres and uint8 colours → float32 cube points and [0, 1] RGB."""
    return cube_points(points, scene_bounds), unit_colours(colours)


def cube_points(points: np.ndarray, scene_bounds: object) -> np.ndarray:
    """Base-frame points (N, 3) metres → float32 cube coordinates in [-1, 1]."""
    cube = base_to_cube(points, scene_bounds)
    # The float64 → float32 cast can push a point on a face a hair outside; keep it on the face.
    return np.clip(cube, -1.0, 1.0).astype(np.float32)


def unit_colours(colours: np.ndarray) -> np.ndarray:
    """uint8 RGB (N, 3) → float32 in [0, 1], as every cloud the renderer draws has them."""
    return colours.astype(np.float32) / 255.0


def _as_cpu_float(array: np.ndarray | torch.Tensor) -> torch.Tensor:
    if isinstance(array, torch.Tensor):
        return array.detach().to(device="cpu", dtype=torch.float32)
    return torch.as_tensor(np.asarray(array), dtype=torch.float32)


def pad_point_clouds(
    clouds: Sequence[tuple[np.ndarray | torch.Tensor, np.ndarray | torch.Tensor]],
    keep: Sequence[np.ndarray | None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batch clouds of different sizes: ``points`` (B, N_max, 3), ``colours`` (B, N_max, 3)
    float32 and ``valid`` (B, N_max) bool, False on the padding (zeros).

    ``keep``: per cloud, None or an (n,) bool mask of the points to draw (False: left in place
    but never drawn, as the augmentation marks points it moved out of the cube).

    The tensors are on the CPU; move them with ``.to(device)``. An empty cloud is allowed
    (its row is all padding); N_max is 0 when every cloud is empty.
    """
    if len(clouds) == 0:
        raise ValueError("pad_point_clouds needs at least one cloud, got an empty list")
    tensors = []
    for i, (points, colours) in enumerate(clouds):
        p, c = _as_cpu_float(points), _as_cpu_float(colours)
        if p.ndim != 2 or p.shape[1] != 3 or c.shape != p.shape:
            raise ValueError(
                f"cloud {i}: points and colours must both be (n, 3), "
                f"got {tuple(p.shape)} and {tuple(c.shape)}"
            )
        tensors.append((p, c))
    n_max = max(p.shape[0] for p, _ in tensors)
    batch = len(tensors)
    points = torch.zeros(batch, n_max, 3)  # (b, n, 3)
    colours = torch.zeros(batch, n_max, 3)  # (b, n, 3)
    valid = torch.zeros(batch, n_max, dtype=torch.bool)  # (b, n)
    for i, (p, c) in enumerate(tensors):
        points[i, : p.shape[0]] = p
        colours[i, : p.shape[0]] = c
        mask = None if keep is None else keep[i]
        valid[i, : p.shape[0]] = True if mask is None else torch.as_tensor(mask, dtype=torch.bool)
    return points, colours, valid


def fuse_segmentation(observation: Observation, scene_bounds: object) -> np.ndarray:
    """(N,) int32 segmentation ids of the points ``fuse_observation`` returns, in its order
    (−1 where a camera has no segmentation)."""
    bounds = check_bounds(scene_bounds)
    all_points, all_ids = [], []
    for frame in observation.cameras.values():
        points, valid = backproject(frame.depth, frame.camera)
        ids = (
            frame.segmentation
            if frame.segmentation is not None
            else np.full(valid.shape, -1, dtype=np.int32)
        )
        all_points.append(points[valid])
        all_ids.append(ids[valid])
    points = np.concatenate(all_points, axis=0)
    inside = np.all((points >= bounds[:3]) & (points <= bounds[3:]), axis=-1)
    return np.concatenate(all_ids, axis=0)[inside].astype(np.int32)
