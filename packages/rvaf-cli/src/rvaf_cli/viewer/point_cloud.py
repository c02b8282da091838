"""The fused point cloud of one observation in the base frame, with numpy only.

Every camera's depth is back-projected with ``rvaf_core.cameras.backproject`` (OpenCV pixel
centres, camera-to-base extrinsics); pixels without a reading (depth 0) are left out, nothing
else is (no crop to the scene bounds, no subsampling), so the cloud holds exactly the valid
depth pixels of every camera. The model's own fusion (``rvaf_model.geometry.point_cloud``)
crops and subsamples and needs torch, which the viewer must not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvaf_core.cameras import backproject
from rvaf_core.types import Observation


@dataclass(frozen=True, eq=False)
class FusedCloud:
    """The valid depth pixels of every camera of one observation, in the base frame."""

    points: np.ndarray  # (N, 3) float64 metres, base frame
    colours: np.ndarray  # (N, 3) uint8 RGB of the pixel each point comes from
    camera: np.ndarray  # (N,) int64 index into ``cameras``
    cameras: tuple[str, ...]  # camera names, in the observation's order


def fuse_cameras(observation: Observation) -> FusedCloud:
    """Back-project every camera of ``observation`` and concatenate the valid points."""
    points, colours, owners = [], [], []
    names = tuple(observation.cameras)
    for index, name in enumerate(names):
        frame = observation.cameras[name]
        xyz, valid = backproject(frame.depth, frame.camera)  # (H, W, 3), (H, W)
        points.append(xyz[valid])  # (n, 3)
        colours.append(frame.rgb[valid])  # (n, 3)
        owners.append(np.full(int(valid.sum()), index, dtype=np.int64))
    return FusedCloud(
        points=np.concatenate(points).astype(np.float64, copy=False),
        colours=np.concatenate(colours).astype(np.uint8, copy=False),
        camera=np.concatenate(owners),
        cameras=names,
    )
