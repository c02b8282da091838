"""The rig's camera parameters agree with MuJoCo, and depth back-projects onto the objects."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from rvaf_core.cameras import backproject, project
from rvaf_sim.camera_rig import CAMERA_NAMES
from rvaf_sim.rendering import MultiCameraRenderer
from rvaf_sim.simulation import Simulation

BLOCK_HALF = 0.025


@pytest.fixture(scope="module")
def scene():
    # A seed whose block every camera sees, the wrist camera at home included, with the block's
    # centre inside every image: each check below applies to every camera (none skips).
    with Simulation("pick_and_lift", seed=0) as sim:
        yield sim, sim.observe()


@pytest.mark.parametrize("camera", CAMERA_NAMES)
def test_block_pixels_back_project_onto_the_block(scene, camera: str) -> None:
    sim, observation = scene
    frame = observation.cameras[camera]
    mask = frame.segmentation == sim.body_id("block")
    assert mask.sum() > 5, f"the block is not visible from {camera}"
    points, valid = backproject(frame.depth, frame.camera)
    block = sim.body_pose("block")
    local = (points[mask & valid] - block[:3, 3]) @ block[:3, :3]  # into the block's frame
    # Every back-projected point lies on the block: within its half-size plus 3 mm.
    assert np.abs(local).max() <= BLOCK_HALF + 0.003


@pytest.mark.parametrize("camera", CAMERA_NAMES)
def test_the_block_centre_projects_onto_block_pixels(scene, camera: str) -> None:
    sim, observation = scene
    frame = observation.cameras[camera]
    uv, z = project(sim.body_pose("block")[:3, 3], frame.camera)
    u, v = np.round(uv).astype(int)
    assert z > 0, f"the block centre is behind the {camera} camera"
    assert 0 <= u < frame.camera.width, f"the block centre is outside the {camera} image"
    assert 0 <= v < frame.camera.height, f"the block centre is outside the {camera} image"
    window = frame.segmentation[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2]
    assert (window == sim.body_id("block")).any()


def test_intrinsics_and_extrinsics_match_the_model(scene) -> None:
    sim, observation = scene
    for name, frame in observation.cameras.items():
        cam = sim.model.camera(name).id
        fovy = np.radians(sim.model.cam_fovy[cam])
        expected_f = frame.camera.height / (2 * np.tan(fovy / 2))
        assert frame.camera.intrinsics[1, 1] == pytest.approx(expected_f)
        np.testing.assert_allclose(frame.camera.extrinsics[:3, 3], sim.data.cam_xpos[cam])
        # OpenCV z (forward) is MuJoCo's −z.
        forward = -sim.data.cam_xmat[cam].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(frame.camera.extrinsics[:3, 2], forward, atol=1e-12)


def test_images_have_the_documented_types(scene) -> None:
    _, observation = scene
    assert set(observation.cameras) == set(CAMERA_NAMES)
    for frame in observation.cameras.values():
        assert frame.rgb.shape == (128, 128, 3)
        assert frame.rgb.dtype == np.uint8
        assert frame.depth.dtype == np.float32
        assert np.isfinite(frame.depth).all()
        assert frame.segmentation.dtype == np.int32
        assert (frame.depth[frame.segmentation == -1] == 0).all()


def test_skipping_segmentation_gives_the_same_images(scene) -> None:
    """The bridge's cheaper path (no segmentation pass, background from the far plane) must
    give the same RGB and depth as the full one."""
    sim, observation = scene
    # The far-plane rule is only exercised where some pixel shows no geometry.
    assert any((f.segmentation == -1).any() for f in observation.cameras.values())
    rig = sim.config.rig
    with MultiCameraRenderer(sim.model, rig.cameras, rig.width, rig.height) as renderer:
        cheap = renderer.render(sim.data, segmentation=False)
    for name, frame in observation.cameras.items():
        assert cheap[name].segmentation is None
        np.testing.assert_array_equal(cheap[name].rgb, frame.rgb)
        np.testing.assert_array_equal(cheap[name].depth, frame.depth)


def test_rendering_runs_headless_through_egl() -> None:
    import os

    assert os.environ.get("MUJOCO_GL") in ("egl", "osmesa")
    assert mujoco.__version__


# A table, and above it a drawn site with no geom: Meta-World's goal markers are such sites.
_MARKER_SCENE = """
<mujoco>
  <worldbody>
    <camera name="above" pos="0 0 1" xyaxes="1 0 0 0 1 0" fovy="40"/>
    <geom name="table" type="box" size="0.5 0.5 0.01" rgba="0.6 0.5 0.4 1"/>
    <body name="holder" pos="0 0 0.4">
      <site name="marker" type="sphere" size="0.05" rgba="1 0 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_a_drawn_site_is_geometry_in_the_depth_and_the_segmentation() -> None:
    """A site the RGB shows (a goal marker) has its own depth and its body's label, on both
    rendering paths; otherwise its colour would be dropped from the point cloud."""
    model = mujoco.MjModel.from_xml_string(_MARKER_SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with MultiCameraRenderer(model, ["above"], 32, 32) as renderer:
        frame = renderer.render(data)["above"]
        cheap = renderer.render(data, segmentation=False)["above"]
    holder = model.body("holder").id
    marker = frame.segmentation == holder
    assert marker.sum() > 5, "the marker is not drawn"
    points, valid = backproject(frame.depth, frame.camera)
    assert valid[marker].all()
    centre = data.site("marker").xpos
    distance = np.linalg.norm(points[marker] - centre, axis=-1)
    assert distance.max() <= 0.05 + 0.003  # on the sphere, not on the table 0.4 m below
    red = frame.rgb[marker].astype(int)
    assert (red[:, 0] > red[:, 1:].max(axis=1) + 30).all()  # and these are the red pixels
    np.testing.assert_array_equal(cheap.depth, frame.depth)
