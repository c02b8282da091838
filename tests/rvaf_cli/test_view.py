"""``rvaf view``: a tiny dataset and a tiny evaluation written to ``.rrd`` files headlessly,
read back with rerun's own reader (``rerun.chunk.RrdReader``), and the command's refusals.

The dataset is written with ``rvaf_core``'s writer (two 32×32 cameras, two episodes of three
frames, a band of pixels without depth); the evaluation's ``results.json`` with the
evaluation's own dataclasses (``EvalReport``, ``EpisodeResult``, ``KeyframeStep``), so that
a change to what the evaluation stores breaks this test, not the viewer in silence.
"""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from cli_refusals import assert_refused, run_in_process, snapshot

from rvaf_core.cameras import CameraParams, backproject, pinhole_intrinsics
from rvaf_core.dataset import Dataset, DatasetWriter
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform, matrix_to_quat
from rvaf_core.types import CameraFrame, KeyframeAction, Observation

rerun = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from rvaf_cli.viewer.dataset_logging import CLOSED_COLOUR, OPEN_COLOUR  # noqa: E402

SIZE = 32
CAMERAS = (
    CameraParams(
        "top",
        SIZE,
        SIZE,
        pinhole_intrinsics(60.0, SIZE, SIZE),
        make_transform(euler_xyz_to_matrix([np.pi, 0, 0]), [0.4, 0.0, 1.0]),
    ),
    CameraParams(
        "side",
        SIZE,
        SIZE,
        pinhole_intrinsics(60.0, SIZE, SIZE),
        make_transform(euler_xyz_to_matrix([np.pi, 0, 0.7]), [0.5, 0.2, 0.9]),
    ),
)
DOWN = matrix_to_quat(euler_xyz_to_matrix([np.pi, 0.0, 0.0]))


def _observation(f: int) -> Observation:
    frames = {}
    for c, camera in enumerate(CAMERAS):
        depth = np.full((SIZE, SIZE), 0.8 + 0.05 * f, np.float32)
        depth[: 3 + f + c, :] = 0.0  # rows without a reading, a different number per image
        rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
        rgb[..., c] = 200
        frames[camera.name] = CameraFrame(camera, rgb, depth)
    pose = np.array([0.4, 0.0, 0.5 - 0.1 * f, *DOWN])
    return Observation(frames, np.zeros(6), 0.08 - 0.03 * f, pose, 100.0 + 0.5 * f)


def _actions() -> list[KeyframeAction]:
    return [
        KeyframeAction(np.array([0.45, 0.05, 0.3]), DOWN, True, False),
        KeyframeAction(np.array([0.45, 0.05, 0.12]), DOWN, False, False),
    ]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("view") / "data"
    writer = DatasetWriter(
        root,
        creator="tests",
        cameras=[c.name for c in CAMERAS],
        image_size=(SIZE, SIZE),
        scene_bounds=(-0.3, -0.5, -0.05, 0.9, 0.5, 1.2),
        tasks={"reach_box": 1},
        config={},
    )
    for index in range(2):
        writer.write_episode(
            "reach_box",
            index,
            instruction="reach the box",
            variation=0,
            seed=index,
            source="sim",
            success=True,
            frames=[_observation(f) for f in range(3)],
            keyframe_indices=[1, 2],
            keyframe_actions=_actions(),
        )
    return root


def _rgba(colour: tuple[int, int, int]) -> int:
    """rerun's packed colour: 0xRRGGBBAA."""
    red, green, blue = colour
    return (red << 24) | (green << 16) | (blue << 8) | 0xFF


def _chunks(path: Path) -> dict[str, list]:
    """Entity path → its chunks' record batches, from rerun's own reader."""
    by_entity: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        by_entity[chunk.entity_path].append(chunk.to_record_batch())
    return by_entity


def _rows(batches: list, column: str, timeline: str | None = None) -> list[tuple[int, object]]:
    """(time on ``timeline`` or 0, the column's value) for every row holding ``column``."""
    rows = []
    for batch in batches:
        if column not in batch.schema.names:
            continue
        times = batch.column(timeline).to_pylist() if timeline else [0] * batch.num_rows
        for t, value in zip(times, batch.column(column).to_pylist(), strict=True):
            if value is not None:
                rows.append((t, value))
    return sorted(rows, key=lambda r: r[0])


def test_dataset_episode_round_trips_through_an_rrd(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "view" / "episode.rrd"
    result = run_in_process("view", dataset, "--episode", 1, "--save", out)
    assert result.code == 0, result.stderr
    assert "reach_box episode 1" in result.stdout
    assert str(out) in result.stdout
    assert [p.name for p in out.parent.iterdir()] == ["episode.rrd"]  # no temporary left
    chunks = _chunks(out)
    for name in ("top", "side"):
        for child in ("", "/rgb", "/depth"):
            assert f"/world/cameras/{name}{child}" in chunks
    for entity in (
        "/world/point_cloud",
        "/world/gripper",
        "/world/gripper_path",
        "/world/keyframes/0",
        "/world/keyframes/1",
        "/world/scene_bounds",
        "/episode",
    ):
        assert entity in chunks, sorted(chunks)

    episode = Dataset(dataset).load_episode("reach_box", 1)
    clouds = _rows(chunks["/world/point_cloud"], "Points3D:positions", "frame")
    assert [t for t, _ in clouds] == [0, 1, 2]
    for (_f, positions), frame in zip(clouds, episode.frames, strict=True):
        expected = [backproject(v.depth, v.camera) for v in frame.cameras.values()]
        assert len(positions) == sum(int(valid.sum()) for _, valid in expected)
        first_points, first_valid = expected[0]
        np.testing.assert_allclose(positions[0], first_points[first_valid][0], atol=1e-5)

    for k, action in enumerate(episode.keyframe_actions):
        batches = chunks[f"/world/keyframes/{k}"]
        [(_, [translation])] = _rows(batches, "Transform3D:translation")
        np.testing.assert_allclose(translation, action.position, atol=1e-6)
        [(_, [quaternion])] = _rows(batches, "Transform3D:quaternion")
        np.testing.assert_allclose(quaternion, action.quaternion, atol=1e-6)
        [(_, [label])] = _rows(batches, "Boxes3D:labels")
        assert label.endswith("open" if action.gripper_open else "closed")
        [(_, [colour])] = _rows(batches, "Boxes3D:colors")
        assert colour == _rgba(OPEN_COLOUR if action.gripper_open else CLOSED_COLOUR)

    side = chunks["/world/cameras/side"]
    [intrinsics] = _rows(side, "Pinhole:image_from_camera", "frame")[0][1]
    # rerun stores the 3×3 matrix column-major
    np.testing.assert_allclose(np.reshape(intrinsics, (3, 3)).T, CAMERAS[1].intrinsics, atol=1e-4)
    [translation] = _rows(side, "Transform3D:translation", "frame")[0][1]
    np.testing.assert_allclose(translation, CAMERAS[1].extrinsics[:3, 3], atol=1e-6)
    [meter] = _rows(chunks["/world/cameras/top/depth"], "DepthImage:meter", "frame")[0][1]
    assert meter == 1.0
    times = _rows(chunks["/world/point_cloud"], "Points3D:positions", "time")
    assert [t.total_seconds() for t, _ in times] == [0.0, 0.5, 1.0]  # since the first frame


def test_dataset_layout_frames_the_scene_cube(dataset: Path, tmp_path: Path) -> None:
    """The saved recording carries the layout: a 3D view looking at the scene cube's centre
    (not at the far floor the fused cloud reaches) without the depth images drawn as points
    over the cloud, and one image view per camera and kind."""
    from rvaf_cli.viewer.dataset_layout import EYE_DISTANCE

    out = tmp_path / "layout.rrd"
    assert run_in_process("view", dataset, "--save", out).code == 0
    reader = RrdReader(out)
    [blueprint] = reader.blueprints()
    eyes, origins, queries = [], [], []
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        if "EyeControls3D:look_target" in batch.schema.names:
            eyes.append(
                [
                    batch.column(f"EyeControls3D:{name}").to_pylist()[0][0]
                    for name in ("look_target", "position")
                ]
            )
        if "ViewContents:query" in batch.schema.names:
            queries += batch.column("ViewContents:query").to_pylist()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins += [o[0] for o in batch.column("ViewBlueprint:space_origin").to_pylist()]
    bounds = Dataset(dataset).scene_bounds
    [(target, position)] = eyes
    np.testing.assert_allclose(target, (bounds[:3] + bounds[3:]) / 2, atol=1e-6)
    diagonal = np.linalg.norm(bounds[3:] - bounds[:3])
    np.testing.assert_allclose(
        np.linalg.norm(np.subtract(position, target)), EYE_DISTANCE * diagonal, rtol=1e-5
    )
    for name in ("top", "side"):
        for kind in ("rgb", "depth"):
            assert f"world/cameras/{name}/{kind}" in {o.lstrip("/") for o in origins}, origins
    [scene_query] = [q for q in queries if "+ /world/**" in q]
    assert {f"- /world/cameras/{name}/depth" for name in ("top", "side")} <= set(scene_query)


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An evaluation directory as ``rvaf eval`` writes it: one success, one failure."""
    from rvaf_sim.evaluation import EpisodeResult, EvalConfig, EvalReport
    from rvaf_sim.failure_analysis import KeyframeStep

    def step(position, expert, gripper_open, error):
        return KeyframeStep(
            position=position,
            quaternion=(1.0, 0.0, 0.0, 0.0),
            gripper_open=gripper_open,
            ignore_collisions=False,
            nearest_object="red_block",
            reached=True,
            unreachable=False,
            expert_position=expert,
            expert_object="red_block" if expert is not None else "",
            position_error=error,
            rotation_error=None if expert is None else 0.1,
            gripper_matches=None if expert is None else True,
            collision_flag_matches=None if expert is None else True,
        )

    success = EpisodeResult(
        "reach_target",
        1_500_000,
        "reach the red target",
        True,
        1,
        run=0,
        keyframes=(step((0.4, 0.1, 0.2), (0.41, 0.1, 0.2), True, 0.01),),
    )
    failure = EpisodeResult(
        "pick_and_lift",
        1_500_001,
        "pick up the red block",
        False,
        3,
        reason="not done after 3 steps",
        run=0,
        failure="off_target",
        keyframes=(
            step((0.5, 0.0, 0.3), (0.5, 0.05, 0.1), True, 0.2),
            step((0.5, 0.0, 0.1), (0.5, 0.05, 0.1), False, 0.05),
            step((0.5, 0.0, 0.4), None, False, None),
        ),
    )
    out = tmp_path_factory.mktemp("view") / "eval"
    config = EvalConfig(tasks=("reach_target", "pick_and_lift"), episodes=1, runs=1)
    EvalReport(config, [success, failure]).write(out)
    return out


def test_evaluation_round_trips_through_an_rrd(evaluation: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval.rrd"
    result = run_in_process("view", evaluation, "--save", out)
    assert result.code == 0, result.stderr
    assert "2 evaluation episodes (1 succeeded), 4 keyframe steps" in result.stdout
    chunks = _chunks(out)
    predicted = _rows(chunks["/world/predicted/keyframes"], "Points3D:positions", "episode")
    assert [t for t, _ in predicted] == [0, 1]
    np.testing.assert_allclose(predicted[1][1], [(0.5, 0, 0.3), (0.5, 0, 0.1), (0.5, 0, 0.4)])
    expert = _rows(chunks["/world/expert/keyframes"], "Points3D:positions", "episode")
    assert [len(p) for _, p in expert] == [1, 2]  # the expert's plan had two steps
    colours = _rows(chunks["/world/predicted/keyframes"], "Points3D:colors", "episode")
    assert colours[1][1] == [_rgba(OPEN_COLOUR), _rgba(CLOSED_COLOUR), _rgba(CLOSED_COLOUR)]
    assert [v for _, v in _rows(chunks["/plots/success"], "Scalars:scalars", "episode")] == [
        [1.0],
        [0.0],
    ]
    texts = _rows(chunks["/evaluation/episode"], "TextDocument:text", "episode")
    assert "failure: off_target" in texts[1][1][0]
    assert "success" in texts[0][1][0]
    [(_, [summary])] = _rows(chunks["/evaluation/summary"], "TextDocument:text")
    assert "off_target" in summary
    assert "pick_and_lift" in summary


def test_evaluation_episode_and_task_choose_what_is_logged(
    evaluation: Path, tmp_path: Path
) -> None:
    out = tmp_path / "one.rrd"
    assert run_in_process("view", evaluation, "--episode", 1, "--save", out).code == 0
    predicted = _rows(_chunks(out)["/world/predicted/keyframes"], "Points3D:positions", "episode")
    assert [t for t, _ in predicted] == [1]
    out = tmp_path / "task.rrd"
    assert run_in_process("view", evaluation, "--task", "reach_target", "--save", out).code == 0
    predicted = _rows(_chunks(out)["/world/predicted/keyframes"], "Points3D:positions", "episode")
    assert [t for t, _ in predicted] == [0]


def test_refusals_exit_2_and_write_nothing(dataset: Path, evaluation: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    assert_refused(run_in_process("view", tmp_path / "nothing", "--save", out / "a.rrd"), "no such")
    assert_refused(run_in_process("view", out, "--save", out / "a.rrd"), "not a dataset")
    assert_refused(
        run_in_process("view", dataset, "--episode", 7, "--save", out / "a.rrd"),
        "no episode 7",
        "0–1",
    )
    assert_refused(
        run_in_process("view", dataset, "--task", "open_drawer", "--save", out / "a.rrd"),
        "no task 'open_drawer'",
    )
    assert_refused(
        run_in_process("view", evaluation, "--episode", 2, "--save", out / "a.rrd"),
        "no episode 2",
    )
    assert_refused(
        run_in_process(
            "view", evaluation, "--episode", 0, "--task", "pick_and_lift", "--save", out / "a.rrd"
        ),
        "is of task 'reach_target'",
    )
    assert_refused(run_in_process("view", dataset, "--save", out / "a.txt"), ".rrd")
    assert_refused(run_in_process("view", dataset, "--save", out / "a.rrd", "--serve"), "not both")
    assert snapshot(out) == {}


def test_damaged_results_json_is_refused(evaluation: Path, tmp_path: Path) -> None:
    broken = tmp_path / "eval"
    broken.mkdir()
    text = (evaluation / "results.json").read_text().replace('"expert_position"', '"expert_pos"')
    (broken / "results.json").write_text(text)
    assert_refused(
        run_in_process("view", broken, "--save", tmp_path / "a.rrd"),
        "missing field 'expert_position'",
    )
    assert not (tmp_path / "a.rrd").exists()


def test_without_a_display_it_asks_for_save_or_serve(
    dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert_refused(run_in_process("view", dataset), "--save FILE.rrd", "--serve")


def test_without_rerun_it_names_the_extra(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # ``import rerun`` raises ImportError
    assert_refused(
        run_in_process("view", dataset, "--save", tmp_path / "a.rrd"),
        "pip install 'rvaf-cli[view]'",
    )


def test_help_does_not_import_rerun() -> None:
    code = (
        "import sys; from typer.testing import CliRunner; from rvaf_cli.app import app; "
        "r = CliRunner().invoke(app, ['--help']); assert r.exit_code == 0 and 'view' in r.stdout; "
        "assert 'rerun' not in sys.modules, 'rvaf --help imported rerun'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
