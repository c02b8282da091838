"""Rendering the rig's cameras to RGB, depth (metres) and segmentation, headless.

MuJoCo renders through EGL (``MUJOCO_GL=egl``), which works on a CPU-only machine through
Mesa's software rasteriser. The camera parameters are converted here, once, from MuJoCo's camera
axes (looking along −z, y up) to the project's OpenCV axes (z forward, y down).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco  # rvaf_sim/__init__.py has chosen the EGL backend before this import
import numpy as np

from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.geometry import MUJOCO_TO_OPENCV_CAMERA, make_transform
from rvaf_core.types import CameraFrame

BACKGROUND_ID = -1  # segmentation value of pixels that show no geometry
FAR_PLANE_FRACTION = 0.999  # depth this close to the far plane is "no geometry"


def mujoco_camera_params(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int
) -> CameraParams:
    """CameraParams of a MuJoCo camera in its current pose (the world frame is the base frame)."""
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cam_id < 0:
        raise KeyError(f"the model has no camera named {name!r}")
    rotation_mujoco = data.cam_xmat[cam_id].reshape(3, 3)  # columns: camera axes in the world
    rotation = rotation_mujoco @ MUJOCO_TO_OPENCV_CAMERA
    extrinsics = make_transform(rotation, data.cam_xpos[cam_id].copy())
    intrinsics = pinhole_intrinsics(float(model.cam_fovy[cam_id]), width, height)
    return CameraParams(name, width, height, intrinsics, extrinsics)


class MultiCameraRenderer:
    """Renders several cameras of one model; reuse it across frames (GL contexts are costly)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[str],
        width: int,
        height: int,
        *,
        shadows: bool = False,
    ) -> None:
        self.model = model
        self.cameras = tuple(cameras)
        self.width = width
        self.height = height
        self.shadows = shadows
        for name in self.cameras:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
                raise KeyError(f"the model has no camera named {name!r}")
        self._renderer = mujoco.Renderer(model, height, width)
        # Segmentation ids are geoms and sites; the project labels pixels by body (one id per
        # object). A site drawn in the RGB (Meta-World's goal markers) is geometry in the depth
        # too, or its colour would have no point in the cloud.
        self._geom_body = model.geom_bodyid.astype(np.int32)
        self._site_body = model.site_bodyid.astype(np.int32)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> MultiCameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        self._renderer.update_scene(data, camera=camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        return self._renderer.render()

    def render(self, data: mujoco.MjData, *, segmentation: bool = True) -> dict[str, CameraFrame]:
        """One frame of every camera: RGB uint8, depth float32 metres (0 where there is no
        geometry), segmentation int32 body ids (−1 where there is no geometry).

        ``segmentation=False`` skips the segmentation pass (a third of the time; the bridge does
        not send it): pixels at the far clipping plane then count as showing no geometry."""
        frames: dict[str, CameraFrame] = {}
        renderer = self._renderer
        far = float(self.model.vis.map.zfar * self.model.stat.extent)
        for camera in self.cameras:
            rgb = self._render(data, camera).copy()
            renderer.enable_depth_rendering()
            depth = self._render(data, camera).astype(np.float32)
            renderer.disable_depth_rendering()
            if not segmentation:
                depth[depth >= FAR_PLANE_FRACTION * far] = 0.0
                params = mujoco_camera_params(self.model, data, camera, self.width, self.height)
                frames[camera] = CameraFrame(camera=params, rgb=rgb, depth=depth)
                continue
            renderer.enable_segmentation_rendering()
            seg_raw = self._render(data, camera)
            renderer.disable_segmentation_rendering()
            ids, kinds = seg_raw[..., 0], seg_raw[..., 1]
            is_geom = (kinds == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
            is_site = (kinds == int(mujoco.mjtObj.mjOBJ_SITE)) & (ids >= 0)
            labels = np.full(seg_raw.shape[:2], BACKGROUND_ID, dtype=np.int32)
            labels[is_geom] = self._geom_body[ids[is_geom]]
            labels[is_site] = self._site_body[ids[is_site]]
            depth[~(is_geom | is_site)] = 0.0  # the far plane is not a reading
            params = mujoco_camera_params(self.model, data, camera, self.width, self.height)
            frames[camera] = CameraFrame(camera=params, rgb=rgb, depth=depth, segmentation=labels)
        return frames
