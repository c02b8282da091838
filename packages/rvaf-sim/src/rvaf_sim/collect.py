"""``rvaf collect`` for the simulator: expert demonstrations into a dataset, in parallel,
resumable, deterministic for a seed.

Episode ``i`` of a task is recorded from the training seeds ``episode_seed("train", i, a)``
(attempt ``a`` = 0, 1, … while the expert fails), so the same command always writes the same
episodes, whichever worker records them and however often it is restarted. A rerun skips the
episodes already complete on disk; episodes are written atomically, so a killed run loses at
most the episodes in flight.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from rvaf_core.dataset import DatasetWriter
from rvaf_core.keyframes import KeyframeConfig
from rvaf_core.seeds import ATTEMPTS_PER_EPISODE, episode_seed
from rvaf_sim.recording import record_demonstration
from rvaf_sim.scene import SCENE_BOUNDS
from rvaf_sim.simulation import SimConfig
from rvaf_sim.tasks.registry import get_task
from rvaf_sim.video import write_mp4

logger = logging.getLogger(__name__)
CREATOR = "rvaf_sim.collect"


@dataclass(frozen=True)
class CollectConfig:
    """What to collect and how."""

    tasks: tuple[str, ...]  # registered task names
    episodes: int  # per task
    out: Path  # dataset directory (created, or resumed)
    workers: int = 1  # processes recording in parallel
    video: bool = False  # also write videos/<task>/<index>.mp4 of the front camera
    seed_offset: int = 0  # shifts every episode's seed block (--seed)
    # Record in worker processes even with one worker, so that this process never opens a GL
    # context. Callers that go on to import PyTorch's compiler stack need it: Triton's LLVM
    # loaded after Mesa's (software EGL) crashes the process.
    isolate: bool = False
    sim: SimConfig = field(default_factory=SimConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("name at least one task")
        for task in self.tasks:
            get_task(task)  # raises UnknownTaskError listing the registered names
        if self.episodes < 1 or self.workers < 1 or self.seed_offset < 0:
            raise ValueError(
                f"episodes and workers must be >= 1 and seed_offset >= 0, got "
                f"{self.episodes}, {self.workers}, {self.seed_offset}"
            )


@dataclass(frozen=True)
class EpisodeOutcome:
    task: str
    index: int
    seed: int | None  # the seed that gave a successful demo, None if every attempt failed
    attempts: int
    keyframes: int
    failure: str = ""


@dataclass
class CollectReport:
    """What a collection run did."""

    out: Path
    written: list[EpisodeOutcome] = field(default_factory=list)
    skipped_existing: int = 0
    failed: list[EpisodeOutcome] = field(default_factory=list)


def _writer(config: CollectConfig) -> DatasetWriter:
    rig = config.sim.rig
    return DatasetWriter(
        config.out,
        creator=CREATOR,
        cameras=rig.cameras,
        image_size=(rig.height, rig.width),
        scene_bounds=SCENE_BOUNDS,
        tasks={task: get_task(task).variation_count for task in config.tasks},
        config={
            "sim": _jsonable(asdict(config.sim)),
            "keyframes": asdict(config.keyframes),
            "seed_offset": config.seed_offset,
        },
    )


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def record_episode(config: CollectConfig, task: str, index: int) -> EpisodeOutcome:
    """Record episode ``index`` of ``task`` and write it (runs in a worker process)."""
    writer = _writer(config)
    last_failure = ""
    for attempt in range(ATTEMPTS_PER_EPISODE):
        seed = episode_seed("train", index, attempt, offset=config.seed_offset)
        demo = record_demonstration(
            task,
            seed,
            config=config.sim,
            keyframe_config=config.keyframes,
            video_camera="front" if config.video and "front" in config.sim.rig.cameras else None,
        )
        if not demo.run.success or not demo.keyframe_actions:
            last_failure = demo.run.failure_reason or "no keyframe found"
            logger.info("%s episode %d: seed %d failed: %s", task, index, seed, last_failure)
            continue
        writer.write_episode(
            task,
            index,
            instruction=demo.run.instruction,
            variation=demo.run.variation,
            seed=seed,
            source="sim",
            success=True,
            frames=demo.frames,
            keyframe_indices=demo.keyframe_indices,
            keyframe_actions=demo.keyframe_actions,
            extra={
                "attempt": attempt,
                "recorded_frames": demo.recorded_frame_count,
                "record_rate_hz": config.sim.record_rate_hz,
                "keyframe_frames": demo.keyframe_frames,
                "expert_keyframes_reached": [s.reached for s in demo.run.steps],
            },
        )
        if demo.video_frames is not None:
            write_mp4(
                config.out / "videos" / task / f"{index:06d}.mp4",
                demo.video_frames,
                fps=config.sim.record_rate_hz,
            )
        return EpisodeOutcome(task, index, seed, attempt + 1, len(demo.keyframe_actions))
    return EpisodeOutcome(task, index, None, ATTEMPTS_PER_EPISODE, 0, last_failure)


def _missing(config: CollectConfig, writer: DatasetWriter) -> Iterator[tuple[str, int]]:
    for task in config.tasks:
        done = set(writer.episode_indices(task))
        for index in range(config.episodes):
            if index not in done:
                yield task, index


def collect(config: CollectConfig, *, progress: bool = True) -> CollectReport:
    """Record the missing episodes of every task into ``config.out``."""
    writer = _writer(config)  # creates dataset.json once, before any worker starts
    todo = list(_missing(config, writer))
    report = CollectReport(config.out)
    report.skipped_existing = len(config.tasks) * config.episodes - len(todo)
    bar = tqdm(total=len(todo), desc="collect", unit="demo", disable=not progress)
    try:
        for outcome in _run(config, todo):
            (report.written if outcome.seed is not None else report.failed).append(outcome)
            bar.update(1)
            bar.set_postfix(task=outcome.task, failed=len(report.failed))
    finally:
        bar.close()
    return report


def _run(config: CollectConfig, todo: Sequence[tuple[str, int]]) -> Iterator[EpisodeOutcome]:
    if (config.workers == 1 and not config.isolate) or not todo:
        for task, index in todo:
            yield record_episode(config, task, index)
        return
    # Fresh interpreters: each worker opens its own GL context and MuJoCo models.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=config.workers, mp_context=context) as pool:
        futures = [pool.submit(record_episode, config, task, index) for task, index in todo]
        for future in as_completed(futures):
            yield future.result()
