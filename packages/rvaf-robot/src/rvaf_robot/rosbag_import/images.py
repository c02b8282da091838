"""Decoding ``sensor_msgs/Image`` and ``sensor_msgs/CameraInfo`` messages (as deserialised by
``rosbags``) into this project's arrays: RGB uint8, depth float32 metres (0 = no reading),
intrinsics (3, 3)."""

from __future__ import annotations

from typing import Any

import numpy as np

from rvaf_robot.rosbag_import.errors import BagError

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8")
# depth encodings → (numpy dtype, metres per unit): 16-bit depth is millimetres (REP 118)
DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {
    "16UC1": ("u2", 0.001),
    "mono16": ("u2", 0.001),
    "32FC1": ("f4", 1.0),
}


class ImageError(BagError):
    """An image that cannot be read: unknown encoding, or a size that its data do not have."""


def stamp_seconds(header: Any) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def _pixels(msg: Any, channels: int, dtype: np.dtype, topic: str) -> np.ndarray:
    data = np.asarray(msg.data, dtype=np.uint8)
    row = msg.width * channels * dtype.itemsize
    if msg.step < row or data.size != msg.step * msg.height:
        raise ImageError(
            f"{topic}: a {msg.width}×{msg.height} {msg.encoding} image needs rows of at least "
            f"{row} bytes and step × height = {msg.step * msg.height} bytes; it has step "
            f"{msg.step} and {data.size} bytes"
        )
    rows = data.reshape(msg.height, msg.step)[:, :row]
    return np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width, channels)


def color_image(msg: Any, topic: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    if msg.encoding not in COLOR_ENCODINGS:
        raise ImageError(
            f"{topic}: colour encoding {msg.encoding!r} is not supported; use one of "
            f"{', '.join(COLOR_ENCODINGS)}"
        )
    channels = 4 if msg.encoding.endswith("a8") else 3
    pixels = _pixels(msg, channels, np.dtype(np.uint8), topic)[..., :3]
    if msg.encoding.startswith("bgr"):
        pixels = pixels[..., ::-1]
    return np.ascontiguousarray(pixels)


def depth_image(msg: Any, topic: str) -> np.ndarray:
    """(H, W) float32 metres; NaN and ±inf (REP 118: no reading, too near, too far) become 0."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ImageError(
            f"{topic}: depth encoding {msg.encoding!r} is not supported; use one of "
            f"{', '.join(DEPTH_ENCODINGS)}"
        )
    kind, metres_per_unit = DEPTH_ENCODINGS[msg.encoding]
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    depth = _pixels(msg, 1, dtype, topic)[..., 0].astype(np.float32) * np.float32(metres_per_unit)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def intrinsics(info: Any, topic: str) -> np.ndarray:
    """K (3, 3) of a CameraInfo, checked to be a pinhole matrix."""
    K = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0.0, 0.0, 1.0])):
        raise ImageError(f"{topic}: K = {K.tolist()} is not a pinhole matrix (fx, fy > 0)")
    return K
