"""Camera parameters validate, and projection inverts back-projection."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.cameras import (
    CameraParams,
    DepthError,
    backproject,
    pinhole_intrinsics,
    project,
)
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform


def _camera(width: int = 8, height: int = 6) -> CameraParams:
    # Looking down from 1 m above the base origin: camera z (forward) = base −z.
    R = euler_xyz_to_matrix([np.pi, 0.0, 0.0])
    return CameraParams(
        "front",
        width,
        height,
        pinhole_intrinsics(60.0, width, height),
        make_transform(R, [0.0, 0.0, 1.0]),
    )


def test_pinhole_intrinsics_of_a_centred_camera() -> None:
    K = pinhole_intrinsics(90.0, 128, 128)
    assert K[0, 0] == pytest.approx(64.0)
    assert K[1, 1] == pytest.approx(64.0)
    assert (K[0, 2], K[1, 2]) == (63.5, 63.5)  # integer pixel centres: (W − 1) / 2


def test_the_centre_ray_hits_the_point_below_the_camera() -> None:
    cam = _camera(9, 7)  # odd sizes: a pixel sits exactly on the optical axis
    depth = np.full((7, 9), 0.6, dtype=np.float32)
    points, valid = backproject(depth, cam)
    assert valid.all()
    np.testing.assert_allclose(points[3, 4], [0.0, 0.0, 0.4], atol=1e-6)
    # Image x (right) is base x; image y (down) is base −y for this downward camera.
    assert points[3, 8, 0] > 0
    assert points[6, 4, 1] < 0


def test_project_inverts_backproject() -> None:
    cam = _camera()
    depth = np.random.default_rng(0).uniform(0.2, 1.5, size=(6, 8)).astype(np.float32)
    points, _ = backproject(depth, cam)
    uv, z = project(points, cam)
    v, u = np.meshgrid(np.arange(6), np.arange(8), indexing="ij")
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-4)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-4)
    np.testing.assert_allclose(z, depth, atol=1e-5)


def test_zero_depth_is_no_reading() -> None:
    depth = np.zeros((6, 8), dtype=np.float32)
    depth[0, 0] = 0.5
    _, valid = backproject(depth, _camera())
    assert valid.sum() == 1


@pytest.mark.parametrize(
    ("value", "match"), [(np.nan, "NaN"), (np.inf, "NaN or infinite"), (-0.1, "negative")]
)
def test_invalid_depth_is_a_clear_error(value: float, match: str) -> None:
    depth = np.ones((6, 8), dtype=np.float32)
    depth[2, 3] = value
    with pytest.raises(DepthError, match=match):
        backproject(depth, _camera())


def test_depth_of_the_wrong_shape_is_rejected() -> None:
    with pytest.raises(DepthError, match="shape"):
        backproject(np.ones((8, 6), dtype=np.float32), _camera())


def test_camera_params_validate_and_round_trip_through_json() -> None:
    cam = _camera()
    again = CameraParams.from_json(cam.to_json())
    np.testing.assert_array_equal(again.intrinsics, cam.intrinsics)
    np.testing.assert_array_equal(again.extrinsics, cam.extrinsics)
    bad = cam.extrinsics.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rigid"):
        CameraParams("x", 8, 6, cam.intrinsics, bad)
    with pytest.raises(ValueError, match="size"):
        CameraParams("x", 0, 6, cam.intrinsics, cam.extrinsics)
