"""The Meta-World adapter's observations in this project's frames (runs in suites/metaworld's
environment: `uv run --project suites/metaworld pytest tests/metaworld_env`; skipped elsewhere)."""

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="Meta-World runs in its own environment (suites/metaworld)")

from rvaf_core.cameras import backproject
from rvaf_sim.metaworld.environment import DEFAULT_CAMERAS, SCENE_BOUNDS, MetaWorldEpisode

SEED = 1_500_000  # a test-split seed


@pytest.fixture(scope="module")
def episode():
    with MetaWorldEpisode("pick-place", SEED) as ep:
        yield ep


def test_a_seed_is_one_instance_whatever_ran_before(episode):
    with MetaWorldEpisode("pick-place", SEED) as again:
        np.testing.assert_array_equal(again.body_position("obj"), episode.body_position("obj"))
    with MetaWorldEpisode("pick-place", SEED + 1) as other:
        assert np.linalg.norm(other.body_position("obj") - episode.body_position("obj")) > 1e-3


def test_every_camera_backprojects_the_puck_onto_the_puck(episode):
    observation = episode.observe()
    assert tuple(observation.cameras) == DEFAULT_CAMERAS
    puck_body = episode.model.body("obj").id
    puck = episode.body_position("obj")
    for name, frame in observation.cameras.items():
        points, valid = backproject(frame.depth, frame.camera)
        on_puck = (frame.segmentation == puck_body) & valid
        assert on_puck.sum() >= 3, f"{name} does not see the puck"
        # the puck is a cylinder of radius ~2 cm: every pixel of it lies within 4 cm of its body
        distances = np.linalg.norm(points[on_puck] - puck, axis=-1)
        assert distances.max() < 0.04, (name, distances.max())


def test_reachs_goal_marker_is_in_the_point_cloud():
    """reach's goal is a drawn site in mid-air, not a geom: its pixels must carry its own
    depth, or the policy sees a red patch with no point behind it."""
    with MetaWorldEpisode("reach", SEED) as ep:
        observation = ep.observe()
        goal = np.array(ep.env._target_pos)
    seen_by = 0
    for frame in observation.cameras.values():
        points, valid = backproject(frame.depth, frame.camera)
        near = np.linalg.norm(points - goal, axis=-1) < 0.025  # the marker's radius is 2 cm
        seen_by += int((near & valid).sum() >= 2)
    assert seen_by >= 3, f"the goal marker is in the cloud of only {seen_by} cameras"


def test_the_hand_camera_moves_with_the_hand_and_its_extrinsics_follow():
    with MetaWorldEpisode("reach", SEED) as ep:
        before = ep.observe().cameras["gripperPOV"].camera.extrinsics
        tool_before = ep.tool_position()
        for _ in range(15):
            ep.step(np.array([1.0, 0.0, 0.0, -1.0]))  # 15 steps of +1 cm in x
        after = ep.observe().cameras["gripperPOV"].camera.extrinsics
        moved = ep.tool_position() - tool_before
    assert moved[0] > 0.05
    np.testing.assert_allclose(after[:3, 3] - before[:3, 3], moved, atol=0.02)


def test_the_table_and_the_hand_are_inside_the_scene_cube(episode):
    low, high = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    for point in (episode.tool_position(), episode.body_position("obj"), episode.env._target_pos):
        assert np.all(point > low), point
        assert np.all(point < high), point


def test_steps_past_metaworlds_limit_are_refused():
    with MetaWorldEpisode("reach", SEED) as ep:
        ep.steps = 500
        with pytest.raises(RuntimeError, match="500 steps"):
            ep.step(np.zeros(4))
