"""Meta-World demonstrations into the dataset format, and their keyframes executed back (runs
in suites/metaworld's environment: `uv run --project suites/metaworld pytest tests/metaworld_env`;
skipped elsewhere)."""

import warnings

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="Meta-World runs in its own environment (suites/metaworld)")

from metaworld.policies import ENV_POLICY_MAP

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_core.seeds import TRAIN_SEEDS
from rvaf_sim.metaworld.collection import CREATOR, collect_metaworld
from rvaf_sim.metaworld.demonstrations import (
    KEYFRAMES,
    RecordConfig,
    between_steps,
    record_demonstration,
    render_state,
    settled_gripper_states,
)
from rvaf_sim.metaworld.environment import DEFAULT_CAMERAS, SCENE_BOUNDS, MetaWorldEpisode
from rvaf_sim.metaworld.execution import replay_keyframes, run_keyframe_episode
from rvaf_sim.metaworld.mujoco_state import MuJoCoState
from rvaf_sim.metaworld.suite import metaworld_task

SIZE = 32  # pixels: small, the tests look at geometry and bookkeeping, not at pictures
CONFIG = RecordConfig(image_size=SIZE)
TASKS = ("reach", "drawer-open")


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("metaworld") / "dataset"
    report = collect_metaworld(TASKS, 1, out, config=CONFIG, progress=False)
    return out, report


def expert_actions(episode, steps):
    """Drive ``episode`` with its scripted policy for ``steps`` steps, as the recorder does."""
    policy = ENV_POLICY_MAP[episode.task.env_id]()
    for _ in range(steps):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            episode.step(policy.get_action(episode.last_obs))


def test_every_task_gets_a_successful_demonstration_from_a_training_seed(collected):
    out, report = collected
    assert [t.task for t in report.tasks] == list(TASKS)
    for task in report.tasks:
        assert task.written == 1
        assert task.failed_episodes == ()
        assert task.expert_successes >= 1
    dataset = Dataset(out)
    for task in TASKS:
        episode = dataset.load_episode(task, 0)
        assert episode.success
        assert episode.seed in TRAIN_SEEDS
        assert episode.instruction == metaworld_task(task).instruction
        assert len(episode.keyframe_actions) >= 1
        assert episode.extra["expert_success_step"] <= episode.extra["expert_steps"]


def test_the_dataset_reads_back_with_the_right_shapes_units_and_cameras(collected):
    out, _ = collected
    dataset = Dataset(out)
    assert dataset.creator == CREATOR
    assert dataset.cameras == DEFAULT_CAMERAS
    assert dataset.image_size == (SIZE, SIZE)
    np.testing.assert_array_equal(dataset.scene_bounds, SCENE_BOUNDS)
    assert dataset.tasks == dict.fromkeys(TASKS, 1)
    assert dataset.config["keyframes"]["velocity_threshold"] == KEYFRAMES.velocity_threshold
    low, high = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    for task in TASKS:
        episode = dataset.load_episode(task, 0)
        frames = episode.frames
        # frame 0 and one per keyframe, the keyframes in order
        assert len(frames) == len(episode.keyframe_actions) + 1
        assert episode.keyframe_indices == tuple(range(1, len(frames)))
        assert frames[0].timestamp == 0.0  # the simulated clock from the first frame
        times = [f.timestamp for f in frames]
        assert times == sorted(times)
        assert len(set(times)) == len(times)
        for frame in frames:
            assert tuple(frame.cameras) == DEFAULT_CAMERAS
            assert frame.joint_positions.shape == (7,)
            assert 0.0 <= frame.gripper_opening < 0.2  # metres between the finger pads
            for view in frame.cameras.values():
                assert view.rgb.shape == (SIZE, SIZE, 3)
                assert view.rgb.dtype == np.uint8
                assert view.depth.shape == (SIZE, SIZE)
                assert view.depth.dtype == np.float32
                seen = view.depth[view.depth > 0]
                # metres: the table a metre or two away, the room's walls within 20 m
                assert seen.size > 0
                assert 0.1 < np.median(seen) < 3.0
                assert seen.max() < 20.0
        hand = frames[0].gripper_pose[3:]
        for action in episode.keyframe_actions:
            assert np.all(action.position > low)
            assert np.all(action.position < high)
            assert action.ignore_collisions
            # Meta-World's hand keeps one orientation: the action's, within the weld's give
            np.testing.assert_allclose(action.quaternion, [0, 0.5**0.5, 0, 0.5**0.5], atol=1e-9)
            assert abs(np.dot(action.quaternion, hand)) > 0.99
    # reaching is one motion; opening a drawer is several (above the handle, down, pull)
    assert len(dataset.load_episode("drawer-open", 0).keyframe_actions) > 1


def test_a_stored_frame_is_what_a_live_render_at_that_step_shows(collected):
    out, _ = collected
    stored = Dataset(out).load_episode("drawer-open", 0)
    step = stored.extra["keyframe_steps"][0]
    with MetaWorldEpisode("drawer-open", stored.seed, image_size=SIZE) as episode:
        expert_actions(episode, step)  # the expert is deterministic: the same run again
        live = episode.observe()
    for name in DEFAULT_CAMERAS:
        np.testing.assert_array_equal(stored.frames[1].cameras[name].rgb, live.cameras[name].rgb)
        np.testing.assert_array_equal(
            stored.frames[1].cameras[name].depth, live.cameras[name].depth
        )
    np.testing.assert_array_equal(stored.frames[1].joint_positions, live.joint_positions)


def test_a_restored_state_renders_and_continues_as_the_live_one():
    with MetaWorldEpisode("drawer-open", TRAIN_SEEDS[3], image_size=SIZE) as episode:
        expert_actions(episode, 20)
        state = MuJoCoState.capture(episode.data)
        live = episode.observe()
        action = np.array([0.3, -0.2, 0.1, 1.0])
        episode.step(action)
        after = episode.data.qpos.copy()
        expert_actions(episode, 15)  # somewhere else
        restored = render_state(episode, state)
        for name in DEFAULT_CAMERAS:
            np.testing.assert_array_equal(restored.cameras[name].rgb, live.cameras[name].rgb)
            np.testing.assert_array_equal(
                restored.cameras[name].segmentation, live.cameras[name].segmentation
            )
        assert restored.timestamp == live.timestamp
        episode.step(action)
        np.testing.assert_allclose(episode.data.qpos, after, atol=1e-12)


def replayed(task, episode):
    actions = iter(episode.keyframe_actions)
    return run_keyframe_episode(
        lambda observation, instruction: next(actions),
        task,
        episode.seed,
        max_keyframes=len(episode.keyframe_actions),
        image_size=SIZE,
    )


@pytest.mark.parametrize("task", TASKS)
def test_replaying_the_stored_keyframes_solves_the_instance(collected, task):
    out, _ = collected
    result = replayed(task, Dataset(out).load_episode(task, 0))
    assert result.success, result
    assert 0 < result.steps <= 500
    assert result.keyframes[-1].success


def test_an_expert_that_fails_is_not_written(tmp_path):
    # three steps are too few for any expert: every attempt fails, nothing is written
    report = collect_metaworld(
        ["reach"],
        1,
        tmp_path / "d",
        config=RecordConfig(image_size=SIZE, step_limit=3),
        progress=False,
    )
    (task,) = report.tasks
    assert task.written == 0
    assert task.failed_episodes == (0,)
    assert task.expert_successes == 0
    assert task.expert_attempts == 8
    assert Dataset(tmp_path / "d").episodes() == []


def test_a_rerun_skips_the_episodes_already_written(collected):
    out, _ = collected
    report = collect_metaworld(["reach"], 1, out, config=CONFIG, progress=False)
    (task,) = report.tasks
    assert task.skipped_existing == 1
    assert task.written == 0
    assert task.expert_attempts == 0


# setting, the dataset.json text it was recorded with, another value, what the refusal names
RECORDING_SETTINGS = [
    (
        "merge_tolerance",
        '"merge_tolerance": 0.005',
        0.02,
        r"merge_tolerance 0\.005, .* --merge-tolerance",
    ),
    ("path_tolerance", '"path_tolerance": null', 0.01, r"path_tolerance None, .* --path-tolerance"),
    ("between_frames", '"between_frames": 0', 2, r"between_frames 0, .* --between-frames"),
]


@pytest.mark.parametrize(("setting", "recorded", "other", "named"), RECORDING_SETTINGS)
def test_a_dataset_is_not_resumed_with_another_recording_setting(
    collected, setting, recorded, other, named
):
    out, _ = collected
    before, episodes = (out / "dataset.json").read_text(), Dataset(out).episodes()
    assert recorded in before
    changed = RecordConfig(image_size=SIZE, **{setting: other})
    with pytest.raises(DatasetError, match=named):
        collect_metaworld(["reach"], 2, out, config=changed, progress=False)
    assert (out / "dataset.json").read_text() == before  # nothing written, nothing lost
    assert Dataset(out).episodes() == episodes


# Experts that move on from a sub-goal without stopping (the stop rule alone found one keyframe
# for button-press-topdown and none of the grasp of peg-insert-side); pick-place grasps.
@pytest.mark.parametrize("task", ["button-press-topdown", "peg-insert-side", "pick-place"])
def test_pausing_at_the_experts_subgoals_gives_keyframes_that_solve_the_instance(task):
    demo = record_demonstration(task, TRAIN_SEEDS[0], CONFIG)
    assert demo.success
    assert len(demo.keyframe_actions) >= 2
    actions = iter(demo.keyframe_actions)
    result = run_keyframe_episode(
        lambda observation, instruction: next(actions),
        task,
        TRAIN_SEEDS[0],
        max_keyframes=len(demo.keyframe_actions),
        image_size=SIZE,
    )
    assert result.success, result


def test_without_the_pauses_the_stop_rule_misses_the_button_presss_approach():
    paused = record_demonstration("button-press-topdown", TRAIN_SEEDS[0], CONFIG)
    plain = record_demonstration(
        "button-press-topdown",
        TRAIN_SEEDS[0],
        RecordConfig(image_size=SIZE, pause_at_subgoals=False),
    )
    assert plain.success
    assert len(plain.keyframe_actions) < len(paused.keyframe_actions)
    # the approach above the button (10 cm over it) is a keyframe only with the pauses
    heights = [a.position[2] for a in paused.keyframe_actions]
    assert max(heights) - min(heights) > 0.05
    assert len(plain.stream.steps) < len(paused.stream.steps)  # the pauses are real steps


def test_a_grasp_takes_effect_where_the_hand_stopped_at_the_object():
    demo = record_demonstration("pick-place", TRAIN_SEEDS[0], CONFIG)
    states = settled_gripper_states(demo.stream)
    commands = np.array([s.gripper_open for s in demo.stream.steps])
    closed_command = int(np.argmin(commands))  # the expert's first close command
    closed_state = int(np.argmin(states))
    assert not commands[closed_command]
    assert closed_state > closed_command  # later: the expert was still on its way down
    step = demo.stream.steps[closed_state]
    still = np.all(np.abs(step.joint_velocities) <= KEYFRAMES.velocity_threshold)
    previous = demo.stream.steps[closed_state - 1].finger_opening
    assert still or abs(step.finger_opening - previous) < 0.001
    first_closed = next(a for a in demo.keyframe_actions if not a.gripper_open)
    # the grasp keyframe is low, at the object, not where the close command was given
    assert first_closed.position[2] < demo.stream.steps[closed_command].mocap_position[2] - 0.005


def repeats(demo, tolerance):
    """Consecutive keyframe pairs with one gripper state within ``tolerance`` metres."""
    pairs = zip(demo.keyframe_actions, demo.keyframe_actions[1:], strict=False)
    return sum(
        a.gripper_open == b.gripper_open and np.linalg.norm(a.position - b.position) <= tolerance
        for a, b in pairs
    )


def test_no_two_consecutive_keyframes_repeat_one_action():
    # a pause while the fingers close makes the stop rule fire once per buffer; the repeats are
    # merged (rvaf_core.keyframe_merging), as by every recorder of this project
    for task in ("pick-place", "peg-insert-side", "push"):
        assert repeats(record_demonstration(task, TRAIN_SEEDS[1], CONFIG), 0.005) == 0, task


def test_a_wider_merge_tolerance_merges_the_creep_at_a_grasp():
    # peg-insert-side's expert creeps about 1 cm per stop while its fingers close on the peg
    default = record_demonstration("peg-insert-side", TRAIN_SEEDS[2], CONFIG)
    wide = record_demonstration(
        "peg-insert-side", TRAIN_SEEDS[2], RecordConfig(image_size=SIZE, merge_tolerance=0.02)
    )
    assert repeats(default, 0.02) > 0
    assert repeats(wide, 0.02) == 0
    assert len(wide.keyframe_actions) < len(default.keyframe_actions)
    with pytest.raises(ValueError, match="merge_tolerance"):
        RecordConfig(merge_tolerance=-0.01)


def test_between_frames_add_states_on_the_way_and_leave_the_keyframes_as_they_were():
    plain = record_demonstration("pick-place", TRAIN_SEEDS[0], CONFIG)
    dense = record_demonstration(
        "pick-place", TRAIN_SEEDS[0], RecordConfig(image_size=SIZE, between_frames=2)
    )
    assert dense.keyframe_steps == plain.keyframe_steps
    for a, b in zip(dense.keyframe_actions, plain.keyframe_actions, strict=True):
        np.testing.assert_array_equal(a.to_vector(), b.to_vector())
    # the keyframes' own frames are the same renderings, now with frames in between
    assert len(dense.frames) > len(plain.frames)
    for dense_index, plain_index in zip(
        dense.keyframe_indices, plain.keyframe_indices, strict=True
    ):
        for name in DEFAULT_CAMERAS:
            np.testing.assert_array_equal(
                dense.frames[dense_index].cameras[name].rgb,
                plain.frames[plain_index].cameras[name].rgb,
            )
    # at most two per motion, each after the previous keyframe and still at least half the
    # motion (and 1 cm) from the keyframe it heads to, in the mocap positions of the stream
    chosen = between_steps(dense.stream, dense.keyframe_steps, 2)
    assert len(dense.frames) == 1 + len(dense.keyframe_steps) + sum(map(len, chosen))
    assert sum(map(len, chosen)) >= len(dense.keyframe_steps)  # most motions get some
    start = dense.stream.initial.mocap_pos[0]
    previous = 0
    for step, on_the_way in zip(dense.keyframe_steps, chosen, strict=True):
        goal = dense.stream.steps[step - 1].mocap_position
        needed = max(0.5 * np.linalg.norm(goal - start), 0.01)
        assert len(on_the_way) <= 2
        for t in on_the_way:
            assert previous < t < step
            assert np.linalg.norm(dense.stream.steps[t - 1].mocap_position - goal) >= needed
        start, previous = goal, step
    with pytest.raises(ValueError, match="between_frames"):
        RecordConfig(between_frames=9)


def test_a_path_tolerance_drops_the_stops_of_a_slow_press_and_the_rest_still_solves():
    # button-press-wall's expert presses the button behind the wall in many short stops
    default = record_demonstration("button-press-wall", TRAIN_SEEDS[0], CONFIG)
    simplified = record_demonstration(
        "button-press-wall", TRAIN_SEEDS[0], RecordConfig(image_size=SIZE, path_tolerance=0.01)
    )
    assert len(simplified.keyframe_actions) < len(default.keyframe_actions) - 2
    # what is kept is a subset of the default's keyframes, ending where it ends
    assert set(simplified.keyframe_steps) <= set(default.keyframe_steps)
    assert simplified.keyframe_steps[-1] == default.keyframe_steps[-1]
    assert len(simplified.frames) == len(simplified.keyframe_actions) + 1
    result = replay_keyframes(
        simplified.keyframe_actions, "button-press-wall", TRAIN_SEEDS[0], image_size=SIZE
    )
    assert result.success, result
    with pytest.raises(ValueError, match="path_tolerance"):
        RecordConfig(path_tolerance=-0.01)


def test_the_path_replay_check_keeps_the_merged_keyframes_where_the_path_rule_breaks_a_replay():
    # dial-turn's expert turns the dial in short stops; on this instance the path rule's
    # straight moves slip off it (measured: its 5 keyframes replayed do not solve it)
    seed = TRAIN_SEEDS[0]
    merged = record_demonstration("dial-turn", seed, CONFIG)
    simplified = record_demonstration(
        "dial-turn", seed, RecordConfig(image_size=SIZE, path_tolerance=0.01)
    )
    checked = record_demonstration(
        "dial-turn",
        seed,
        RecordConfig(image_size=SIZE, path_tolerance=0.01, path_replay_check=True),
    )
    assert simplified.path_rule_kept is None
    assert not replay_keyframes(
        simplified.keyframe_actions, "dial-turn", seed, image_size=SIZE
    ).success
    assert checked.path_rule_kept is False
    assert checked.keyframe_steps == merged.keyframe_steps
    assert len(checked.frames) == len(checked.keyframe_actions) + 1
    assert replay_keyframes(checked.keyframe_actions, "dial-turn", seed, image_size=SIZE).success
    # where the rule's keyframes still solve the instance, they are kept
    kept = record_demonstration(
        "button-press-wall",
        seed,
        RecordConfig(image_size=SIZE, path_tolerance=0.01, path_replay_check=True),
    )
    assert kept.path_rule_kept is True
    assert len(kept.keyframe_actions) < len(
        record_demonstration("button-press-wall", seed, CONFIG).keyframe_actions
    )
    with pytest.raises(ValueError, match="path_replay_check"):
        RecordConfig(path_replay_check=True)


def test_replaying_keyframes_executes_them_as_a_policy_that_gave_them_would():
    demo = record_demonstration("reach", TRAIN_SEEDS[1], CONFIG)
    replayed = replay_keyframes(demo.keyframe_actions, "reach", TRAIN_SEEDS[1], image_size=SIZE)
    actions = iter(demo.keyframe_actions)
    served = run_keyframe_episode(
        lambda observation, instruction: next(actions),
        "reach",
        TRAIN_SEEDS[1],
        max_keyframes=len(demo.keyframe_actions),
        image_size=SIZE,
    )
    assert replayed == served
    assert replayed.success
    with pytest.raises(ValueError, match="at least one"):
        replay_keyframes((), "reach", TRAIN_SEEDS[1])
