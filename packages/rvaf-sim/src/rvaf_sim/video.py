"""Writing episode videos as mp4 (H.264 through imageio's bundled ffmpeg), atomically."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np


def write_mp4(path: Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Write RGB uint8 frames (H, W, 3) to ``path``; a crash leaves no partial file there."""
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    # Even sizes for yuv420p, which every player decodes.
    stack = np.stack(frames)
    height, width = stack.shape[1] // 2 * 2, stack.shape[2] // 2 * 2
    iio.imwrite(
        temporary,
        stack[:, :height, :width],
        extension=".mp4",
        fps=fps,
        codec="libx264",
        macro_block_size=2,
    )
    os.replace(temporary, path)
    return path
