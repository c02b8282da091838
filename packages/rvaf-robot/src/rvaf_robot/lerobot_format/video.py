"""Encoding and decoding the mp4 videos of a LeRobot dataset with the ffmpeg binary that
imageio-ffmpeg ships (extra ``lerobot``; no system FFmpeg needed).

The codec: H.264, lossless (``libx264rgb``, ``-qp 0``), the frames stored as planar RGB
(``gbrp``, H.264's High 4:4:4 Predictive profile). The RGB of a frame comes back exactly
(measured in tests/rvaf_robot/test_lerobot_format.py), where LeRobot's own default (AV1,
``yuv420p``) halves the chroma resolution: on 32×32 per-pixel colour noise, errors of up to ~100
levels even at CRF 0. H.264 is a codec every FFmpeg-based decoder reads, LeRobot's
(torchcodec, PyAV) included; lossless ``libx264`` in ``yuv444p`` would also be LeRobot's
pixel format but loses up to 2 levels in the RGB → YUV conversion, and FFV1 (also lossless)
is not a codec LeRobot names. Every second frame is a key frame (``-g 2``, as LeRobot encodes)
and there are no B-frames (``-bf 0``), so frame k of a file has the presentation time k / fps
and a frame is found by seeking to its time.
"""

from __future__ import annotations

import subprocess
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from rvaf_robot.extras import MissingExtraError
from rvaf_robot.lerobot_format.errors import LeRobotFormatError


@dataclass(frozen=True)
class VideoCodec:
    """How the frames are encoded, and what a decoder reports for the stream."""

    encoder: str  # ffmpeg's encoder
    codec_name: str  # the stream's codec as decoders name it (info.json "video.codec")
    pix_fmt: str  # the pixel format asked of the encoder
    stored_pix_fmt: str  # the stream's pixel format as decoders report it
    options: tuple[str, ...]  # ffmpeg output options


LOSSLESS_H264_RGB = VideoCodec(
    encoder="libx264rgb",
    codec_name="h264",
    pix_fmt="rgb24",
    stored_pix_fmt="gbrp",
    options=("-qp", "0", "-g", "2", "-bf", "0", "-preset", "medium"),
)


def _imageio_ffmpeg() -> ModuleType:
    try:
        import imageio_ffmpeg  # type: ignore[import-untyped]  # no type information
    except ImportError as error:
        raise MissingExtraError("lerobot", "encoding and decoding LeRobot videos", error) from None
    return imageio_ffmpeg


def video_info(codec: VideoCodec, fps: int, height: int, width: int) -> dict[str, object]:
    """The ``info`` entry of a video feature in info.json (the keys LeRobot writes)."""
    return {
        "video.height": height,
        "video.width": width,
        "video.codec": codec.codec_name,
        "video.pix_fmt": codec.stored_pix_fmt,
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": 3,
        "has_audio": False,
    }


class VideoWriter:
    """One mp4 file being written: frames are appended episode after episode.

    Use as a context manager; leaving it with an exception stops ffmpeg and the caller's
    staged directory is discarded with the partial file."""

    def __init__(
        self, path: Path, fps: int, size: tuple[int, int], codec: VideoCodec = LOSSLESS_H264_RGB
    ) -> None:
        self.path = path
        self.height, self.width = size  # (H, W) pixels
        self.frames = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._gen: Generator[None, Any, None] = _imageio_ffmpeg().write_frames(
            str(path),
            (self.width, self.height),
            pix_fmt_in="rgb24",
            pix_fmt_out=codec.pix_fmt,
            fps=fps,
            codec=codec.encoder,
            quality=None,
            macro_block_size=1,  # keep the size as it is (no padding to multiples of 16)
            ffmpeg_log_level="error",
            output_params=list(codec.options),
        )
        self._gen.send(None)  # starts ffmpeg

    def append(self, rgb: np.ndarray) -> None:
        """Add (N, H, W, 3) uint8 frames."""
        if rgb.dtype != np.uint8 or rgb.shape[1:] != (self.height, self.width, 3):
            raise ValueError(
                f"{self.path}: frames must be (N, {self.height}, {self.width}, 3) uint8, "
                f"got {rgb.shape} {rgb.dtype}"
            )
        for frame in rgb:
            self._gen.send(np.ascontiguousarray(frame))
        self.frames += len(rgb)

    def close(self) -> None:
        self._gen.close()  # flushes the encoder and waits for ffmpeg to finish the file

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_video_frames(
    path: Path, start_s: float, count: int, fps: float, size: tuple[int, int]
) -> np.ndarray:
    """``count`` frames (count, H, W, 3) uint8 RGB of ``size`` (H, W) from ``start_s`` seconds on.

    Runs the ffmpeg binary directly (imageio-ffmpeg's ``read_frames`` leaves its pipes open
    when ffmpeg stops by itself after ``-frames:v``). Seeks half a frame early, so that
    rounding in the seek never skips the first frame, and passes the decoded frames through
    unchanged (no frame-rate conversion)."""
    imageio_ffmpeg = _imageio_ffmpeg()
    if not path.is_file():
        raise LeRobotFormatError(f"{path}: video file missing")
    height, width = size
    seek = max(0.0, start_s - 0.5 / fps)
    command = [
        imageio_ffmpeg.get_ffmpeg_exe(),
        "-nostdin",
        "-v", "error",
        "-ss", f"{seek:.6f}",
        "-i", str(path),
        "-frames:v", str(count),
        "-fps_mode", "passthrough",
        "-f", "rawvideo",
        "-pix_fmt", "rgb24",
        "-",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, check=False)
    if result.returncode != 0:
        reason = result.stderr.decode(errors="replace").strip().splitlines()[-1:]
        raise LeRobotFormatError(f"{path}: cannot decode the video ({' '.join(reason)})")
    frame_bytes = height * width * 3
    if len(result.stdout) != count * frame_bytes:
        raise LeRobotFormatError(
            f"{path}: {len(result.stdout) / frame_bytes:g} frame(s) of {width}×{height} from "
            f"{start_s:.4f} s on, expected {count}"
        )
    return np.frombuffer(result.stdout, np.uint8).reshape(count, height, width, 3)
