"""Fusing RGB-D cameras into the cube: a known plane lands where it should, the crop and the
bounds map are right, and variable-size clouds pad into one batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rvaf_core.cameras import CameraParams, DepthError, pinhole_intrinsics
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform
from rvaf_core.types import CameraFrame, Observation
from rvaf_model.geometry.point_cloud import (
    base_to_cube,
    bounds_inside,
    cube_to_base,
    fuse_observation,
    pad_point_clouds,
)
from rvaf_model.geometry.renderer import DEPTH, VirtualViewRenderer

BOUNDS = np.array([-0.3, -0.5, -0.1, 0.7, 0.5, 0.9])  # 1 m on each side, as RVT's
PLANE_Z = 0.05  # metres: the table top the cameras see
W, H = 32, 24


def _down_camera(name: str, position: tuple[float, float, float]) -> CameraParams:
    # Looking straight down: camera z (forward) = base −z, camera x = base x, camera y = base −y.
    R = euler_xyz_to_matrix([np.pi, 0.0, 0.0])
    return CameraParams(name, W, H, pinhole_intrinsics(60.0, W, H), make_transform(R, position))


def _frame(camera: CameraParams, depth: np.ndarray | None = None) -> CameraFrame:
    if depth is None:
        depth = np.full((H, W), camera.extrinsics[2, 3] - PLANE_Z, dtype=np.float32)
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    rgb[..., 0] = np.arange(W, dtype=np.uint8)[None, :] * 8  # red encodes the column
    rgb[..., 1] = np.arange(H, dtype=np.uint8)[:, None] * 10  # green encodes the row
    rgb[..., 2] = 200
    return CameraFrame(camera, rgb, depth)


def _observation(*frames: CameraFrame) -> Observation:
    return Observation(
        cameras={f.camera.name: f for f in frames},
        joint_positions=np.zeros(6),
        gripper_opening=0.04,
        gripper_pose=np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]),
        timestamp=1.7e9,
    )


def _pixel_in_base(camera: CameraParams, u: int, v: int, depth: float) -> np.ndarray:
    # Written out for the down-looking camera: base = (x_cam, −y_cam, −z_cam) + position.
    K = camera.intrinsics
    x_cam = (u - K[0, 2]) / K[0, 0] * depth
    y_cam = (v - K[1, 2]) / K[1, 1] * depth
    return camera.extrinsics[:3, 3] + np.array([x_cam, -y_cam, -depth])


def test_a_plane_seen_from_above_lands_at_its_height_in_the_cube() -> None:
    camera = _down_camera("overhead", (0.2, 0.1, 0.5))
    points, colours = fuse_observation(_observation(_frame(camera)), BOUNDS)
    assert points.dtype == np.float32
    assert colours.dtype == np.float32
    assert points.shape == (W * H, 3)  # the whole plane is inside the bounds
    np.testing.assert_allclose(points[:, 2], 2 * (PLANE_Z + 0.1) / 1.0 - 1, atol=1e-6)
    # Row-major pixels: pixel (u=5, v=7) is point 7·W + 5; its colour encodes (u, v).
    expected = _pixel_in_base(camera, 5, 7, 0.5 - PLANE_Z)
    np.testing.assert_allclose(points[7 * W + 5], base_to_cube(expected, BOUNDS), atol=1e-6)
    np.testing.assert_allclose(colours[7 * W + 5], np.array([40, 70, 200]) / 255.0, atol=1e-7)
    assert points.min() >= -1.0
    assert points.max() <= 1.0


def test_points_outside_the_bounds_and_pixels_without_depth_are_dropped() -> None:
    camera = _down_camera("overhead", (0.2, 0.1, 0.5))
    depth = np.full((H, W), 0.5 - PLANE_Z, dtype=np.float32)
    depth[:3] = 0.0  # no reading in the top three rows
    bounds = BOUNDS.copy()
    bounds[3] = 0.2  # x_max at the camera's x: the half of the plane with x > 0.2 goes
    points, _ = fuse_observation(_observation(_frame(camera, depth)), bounds)
    kept = [
        (u, v)
        for v in range(3, H)
        for u in range(W)
        if _pixel_in_base(camera, u, v, 0.5 - PLANE_Z)[0] <= 0.2
    ]
    assert 0 < len(kept) < W * H
    assert points.shape == (len(kept), 3)
    assert points[:, 0].max() <= 1.0


def test_depth_that_is_nan_raises() -> None:
    frame = _frame(_down_camera("overhead", (0.2, 0.1, 0.5)))
    broken = frame.depth.copy()
    broken[0, 0] = np.nan
    object.__setattr__(frame, "depth", broken)  # bypass the frame's own check on purpose
    with pytest.raises(DepthError):
        fuse_observation(_observation(frame), BOUNDS)


def test_cameras_of_any_names_are_concatenated_in_order() -> None:
    a = _frame(_down_camera("wrist", (0.2, 0.1, 0.5)))
    b = _frame(_down_camera("zenith", (0.0, -0.2, 0.8)))
    points_a, _ = fuse_observation(_observation(a), BOUNDS)
    points_b, _ = fuse_observation(_observation(b), BOUNDS)
    points, colours = fuse_observation(_observation(a, b), BOUNDS)
    np.testing.assert_array_equal(points, np.concatenate([points_a, points_b]))
    assert colours.shape == points.shape


def test_base_and_cube_round_trip_and_the_bounds_map_to_the_faces() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(BOUNDS[:3], BOUNDS[3:], size=(100, 3))
    np.testing.assert_allclose(cube_to_base(base_to_cube(base, BOUNDS), BOUNDS), base, atol=1e-12)
    np.testing.assert_allclose(base_to_cube(BOUNDS[:3], BOUNDS), [-1, -1, -1])
    np.testing.assert_allclose(base_to_cube(BOUNDS[3:], BOUNDS), [1, 1, 1])
    assert base_to_cube(base.astype(np.float32), BOUNDS).dtype == np.float32


def test_unequal_bounds_give_an_anisotropic_map() -> None:
    bounds = np.array([0.0, 0.0, 0.0, 2.0, 1.0, 0.5])
    np.testing.assert_allclose(base_to_cube([1.0, 0.5, 0.25], bounds), [0, 0, 0])
    np.testing.assert_allclose(base_to_cube([1.5, 0.75, 0.375], bounds), [0.5, 0.5, 0.5])


@pytest.mark.parametrize("bounds", [[0, 0, 0, 1, 1], [0, 0, 0, 1, 0, 1], [0, 0, 0, 1, np.nan, 1]])
def test_bad_bounds_raise(bounds: list[float]) -> None:
    with pytest.raises(ValueError, match="scene_bounds"):
        base_to_cube(np.zeros(3), bounds)


def test_pad_point_clouds_marks_the_padding() -> None:
    a = (np.ones((3, 3), np.float32), np.full((3, 3), 0.5, np.float32))
    b = (torch.full((5, 3), -0.5), torch.zeros(5, 3))
    empty = (np.zeros((0, 3)), np.zeros((0, 3)))
    points, colours, valid = pad_point_clouds([a, b, empty])
    assert points.shape == colours.shape == (3, 5, 3)
    assert valid.tolist() == [[True] * 3 + [False] * 2, [True] * 5, [False] * 5]
    assert torch.equal(points[0, :3], torch.ones(3, 3))
    assert torch.equal(points[0, 3:], torch.zeros(2, 3))
    assert torch.equal(colours[1], torch.zeros(5, 3))
    with pytest.raises(ValueError, match="at least one"):
        pad_point_clouds([])
    with pytest.raises(ValueError, match="cloud 0"):
        pad_point_clouds([(np.zeros((4, 2)), np.zeros((4, 2)))])


def test_one_camera_fused_and_rendered_shows_the_plane_from_above() -> None:
    camera = _down_camera("only", (0.2, 0.0, 1.0))
    points, colours, valid = pad_point_clouds(
        [fuse_observation(_observation(_frame(camera)), BOUNDS)]
    )
    images = VirtualViewRenderer(16, ("top", "front"), point_radius_px=1).render(
        points, colours, valid
    )
    top_depth = images[0, 0, DEPTH]
    plane_cube_z = 2 * (PLANE_Z + 0.1) - 1
    seen = top_depth[top_depth >= 0]
    assert seen.numel() > 0
    torch.testing.assert_close(seen, torch.full_like(seen, (1 - plane_cube_z) / 2))


def test_a_box_is_inside_another_only_when_every_face_is() -> None:
    outer = (-0.05, -0.5, -0.05, 0.95, 0.5, 0.95)
    assert bounds_inside(outer, outer)  # a box holds itself
    assert bounds_inside((0.18, -0.32, -0.05, 0.82, 0.32, 0.59), outer)
    for face in range(6):  # one face pushed 1 cm outward is outside
        moved = list(outer)
        moved[face] += -0.01 if face < 3 else 0.01
        assert not bounds_inside(moved, outer)
        assert bounds_inside(outer, moved)
