"""Camera parameters and the pixel ↔ base-frame geometry of RGB-D images.

Conventions (docs/ARCHITECTURE.md): intrinsics K are 3×3 in pixels; extrinsics are the 4×4
camera-to-base transform with OpenCV camera axes (x right, y down, z forward); depth is H×W
float32 metres with 0 = no reading. NaN or negative depth is invalid and raises ``DepthError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rvaf_core.geometry import check_rigid_transform, invert_transform, transform_points


class DepthError(ValueError):
    """A depth image that breaks the convention (NaN, infinite or negative values, bad shape)."""


@dataclass(frozen=True, eq=False)
class CameraParams:
    """One camera: name, image size, intrinsics and camera-to-base extrinsics."""

    name: str
    width: int  # pixels
    height: int  # pixels
    intrinsics: np.ndarray  # (3, 3) K in pixels
    extrinsics: np.ndarray  # (4, 4) T_base_cam, OpenCV camera axes, metres

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("camera name must not be empty")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"camera {self.name!r}: size must be positive, got {self.width}×{self.height}"
            )
        K = np.asarray(self.intrinsics, dtype=np.float64)
        T = np.asarray(self.extrinsics, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(
                f"camera {self.name!r}: intrinsics must be a finite (3, 3) matrix, "
                f"got shape {K.shape}"
            )
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise ValueError(
                f"camera {self.name!r}: intrinsics need fx, fy > 0 and a last row "
                f"(0, 0, 1), got {K.tolist()}"
            )
        T = check_rigid_transform(self.extrinsics, f"camera {self.name!r}: extrinsics")
        object.__setattr__(self, "intrinsics", K)
        object.__setattr__(self, "extrinsics", T)

    def to_json(self) -> dict[str, Any]:
        """JSON-able form (lists of floats), as stored in dataset and episode files."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "intrinsics": self.intrinsics.tolist(),
            "extrinsics": self.extrinsics.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CameraParams:
        return cls(
            name=str(data["name"]),
            width=int(data["width"]),
            height=int(data["height"]),
            intrinsics=np.array(data["intrinsics"], dtype=np.float64),
            extrinsics=np.array(data["extrinsics"], dtype=np.float64),
        )


def pinhole_intrinsics(fovy_degrees: float, width: int, height: int) -> np.ndarray:
    """K of an ideal pinhole camera as MuJoCo renders it: fy = H / (2·tan(fovy/2)), fx = fy,
    principal point at the image centre.

    In OpenCV's pixel convention (pixel centres at integer coordinates), the centre of a W-wide
    image is at (W − 1)/2, not W/2: the half pixel matters once sim and OpenCV calibration meet.
    """
    if not 0.0 < fovy_degrees < 180.0:
        raise ValueError(f"fovy must be in (0, 180) degrees, got {fovy_degrees}")
    f = height / (2.0 * math.tan(math.radians(fovy_degrees) / 2.0))
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def check_depth(depth: np.ndarray, camera: CameraParams) -> np.ndarray:
    """Return ``depth`` as float32 after checking it; raise ``DepthError`` otherwise."""
    depth = np.asarray(depth)
    if depth.shape != (camera.height, camera.width):
        raise DepthError(
            f"camera {camera.name!r}: depth must have shape "
            f"{(camera.height, camera.width)}, got {depth.shape}"
        )
    depth = depth.astype(np.float32, copy=False)
    bad = ~np.isfinite(depth)
    if bad.any():
        raise DepthError(
            f"camera {camera.name!r}: {int(bad.sum())} depth pixels are NaN or "
            "infinite; use 0 for 'no reading'"
        )
    if (depth < 0).any():
        raise DepthError(
            f"camera {camera.name!r}: {int((depth < 0).sum())} depth pixels are negative"
        )
    return depth


def backproject(depth: np.ndarray, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Points of every pixel in the base frame: (H, W, 3) metres, and (H, W) validity.

    Pixel (u, v) is the integer pixel centre (OpenCV's convention); pixels without a reading
    (depth 0) are marked invalid.
    """
    depth = check_depth(depth, camera)
    K = camera.intrinsics
    v, u = np.meshgrid(np.arange(camera.height), np.arange(camera.width), indexing="ij")
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    points_cam = np.stack([x, y, depth], axis=-1)  # (H, W, 3) in the camera frame
    return transform_points(camera.extrinsics, points_cam), depth > 0


def project(points: np.ndarray, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame points (…, 3) → pixel coordinates (…, 2) as (u, v) floats, and depth (…)."""
    points_cam = transform_points(invert_transform(camera.extrinsics), points)
    z = points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points_cam[..., :2] / z[..., None]) * np.diag(camera.intrinsics)[:2]
    uv = uv + camera.intrinsics[:2, 2]
    return uv, z
