"""Collecting Meta-World demonstrations into a dataset that ``rvaf train`` reads unchanged.

Episode ``i`` of a task is recorded from the training seeds ``episode_seed("train", i, a)``
(attempt ``a`` = 0, 1, … while the scripted expert fails), as ``rvaf_sim.collect`` does for
the rvaf suite, so evaluation seeds (``val``, ``test``) are never demonstrated, by
construction of ``rvaf_core.seeds``. Only successful demonstrations are written; a rerun skips
the episodes already on disk (each is published whole by ``rvaf_core``'s writer). One process:
a demonstration takes about a second, and Meta-World's environment is not built to fork.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm import tqdm

from rvaf_core.dataset import DatasetError, DatasetInfo, DatasetWriter
from rvaf_core.dataset_format import DATASET_JSON
from rvaf_core.seeds import ATTEMPTS_PER_EPISODE, episode_seed
from rvaf_sim.metaworld.demonstrations import (
    MERGE_TOLERANCE,
    PATH_TOLERANCE,
    MetaWorldDemonstration,
    RecordConfig,
    record_demonstration,
)
from rvaf_sim.metaworld.environment import SCENE_BOUNDS
from rvaf_sim.metaworld.suite import metaworld_task

logger = logging.getLogger(__name__)
CREATOR = "rvaf_sim.metaworld.collection"
# What a keyframe's position is (rvaf_sim.metaworld.demonstrations): stored in dataset.json so
# that whoever executes the dataset's actions knows which point to servo.
KEYFRAME_POSITION = "mocap"


@dataclass(frozen=True)
class TaskCollection:
    """What collecting one task did."""

    task: str
    written: int  # episodes written by this call
    skipped_existing: int  # episodes already on disk
    failed_episodes: tuple[int, ...]  # indices for which every attempt's expert failed
    expert_attempts: int  # scripted runs made by this call
    expert_successes: int  # of which succeeded

    @property
    def expert_success_rate(self) -> float:
        """Successful scripted runs over runs made (nan when none was needed)."""
        if self.expert_attempts == 0:
            return float("nan")
        return self.expert_successes / self.expert_attempts


@dataclass(frozen=True)
class MetaWorldCollectReport:
    out: Path
    tasks: tuple[TaskCollection, ...]


def metaworld_writer(
    out: Path, tasks: Sequence[str], config: RecordConfig, seed_offset: int
) -> DatasetWriter:
    """The dataset writer for Meta-World demonstrations (creates or resumes ``out``).

    A dataset is resumed only with the merge and path tolerances, the path replay check and the
    between frames its episodes were recorded with (the writer would keep the old config and
    mix two recordings without a word); datasets from before a setting was recorded used
    ``MERGE_TOLERANCE``, no path simplification, no replay check and no between frames."""
    existing = out / DATASET_JSON
    if existing.exists():
        recorded = DatasetInfo.read(existing, within=out).config
        # setting: (its value for datasets recorded before it was, the flag that sets it)
        rules = {
            "merge_tolerance": (MERGE_TOLERANCE, "--merge-tolerance"),
            "path_tolerance": (PATH_TOLERANCE, "--path-tolerance"),
            "path_replay_check": (False, "--path-replay-check"),
            "between_frames": (0, "--between-frames"),
        }
        for name, (before, flag) in rules.items():
            value, wanted = recorded.get(name, before), getattr(config, name)
            if value != wanted:
                raise DatasetError(
                    f"{out}: cannot resume writing: its episodes were recorded with {name} "
                    f"{value}, this collection uses {wanted}; collect into a new directory or "
                    f"pass the dataset's {flag}"
                )
    return DatasetWriter(
        out,
        creator=CREATOR,
        cameras=config.cameras,
        image_size=(config.image_size, config.image_size),
        scene_bounds=SCENE_BOUNDS,
        tasks=dict.fromkeys(tasks, 1),  # a Meta-World task has one variation
        config={
            "suite": "metaworld",
            "keyframes": asdict(config.keyframes),
            "keyframe_position": KEYFRAME_POSITION,
            "steps_after_success": config.steps_after_success,
            "step_limit": config.step_limit,
            "segmentation": config.segmentation,
            "pause_at_subgoals": config.pause_at_subgoals,
            "merge_tolerance": config.merge_tolerance,
            "path_tolerance": config.path_tolerance,
            "path_replay_check": config.path_replay_check,
            "between_frames": config.between_frames,
            "seed_offset": seed_offset,
        },
    )


def _write(writer: DatasetWriter, index: int, attempt: int, demo: MetaWorldDemonstration) -> None:
    stream = demo.stream
    writer.write_episode(
        stream.task,
        index,
        instruction=demo.instruction,
        variation=0,
        seed=stream.seed,
        source="sim",
        success=True,
        frames=demo.frames,
        keyframe_indices=demo.keyframe_indices,
        keyframe_actions=demo.keyframe_actions,
        extra={
            "suite": "metaworld",
            "attempt": attempt,
            "expert_steps": len(stream.steps),
            "expert_success_step": stream.success_step,
            "keyframe_steps": list(demo.keyframe_steps),
            "path_rule_kept": demo.path_rule_kept,
        },
    )


def collect_metaworld(
    tasks: Sequence[str],
    episodes: int,
    out: str | Path,
    *,
    seed_offset: int = 0,
    config: RecordConfig | None = None,
    progress: bool = True,
) -> MetaWorldCollectReport:
    """Record the missing episodes ``0 … episodes - 1`` of every task into ``out``.

    ``seed_offset`` shifts every episode's block of training seeds (``episode_seed``). Logs,
    and with ``progress`` also writes under the bar, each task's expert success rate."""
    config = config or RecordConfig()
    names = tuple(dict.fromkeys(metaworld_task(t).name for t in tasks))  # raises on unknown
    if not names or episodes < 1 or seed_offset < 0:
        raise ValueError(
            f"need at least one task, episodes >= 1 and seed_offset >= 0; got {list(tasks)}, "
            f"{episodes}, {seed_offset}"
        )
    writer = metaworld_writer(Path(out), names, config, seed_offset)
    todo = {task: [i for i in range(episodes) if not writer.has_episode(task, i)] for task in names}
    bar = tqdm(
        total=sum(map(len, todo.values())), desc="metaworld", unit="demo", disable=not progress
    )
    reports: list[TaskCollection] = []
    try:
        for task in names:
            attempts = successes = 0
            failed: list[int] = []
            for index in todo[task]:
                for attempt in range(ATTEMPTS_PER_EPISODE):
                    seed = episode_seed("train", index, attempt, offset=seed_offset)
                    demo = record_demonstration(task, seed, config)
                    attempts += 1
                    if demo.success:
                        successes += 1
                        _write(writer, index, attempt, demo)
                        break
                    logger.info("%s episode %d: the expert failed on seed %d", task, index, seed)
                else:
                    failed.append(index)
                bar.update(1)
                bar.set_postfix(task=task, failed=len(failed))
            report = TaskCollection(
                task,
                written=len(todo[task]) - len(failed),
                skipped_existing=episodes - len(todo[task]),
                failed_episodes=tuple(failed),
                expert_attempts=attempts,
                expert_successes=successes,
            )
            reports.append(report)
            line = (
                f"{task}: expert succeeded {successes}/{attempts} "
                f"({report.expert_success_rate:.0%}); wrote {report.written}, "
                f"{report.skipped_existing} already there, {len(failed)} failed"
            )
            logger.info("%s", line)
            if progress:
                bar.write(line)
    finally:
        bar.close()
    return MetaWorldCollectReport(Path(out), tuple(reports))
