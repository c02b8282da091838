"""Reading a LeRobotDataset v3.0, ours or anyone's, with pyarrow and imageio-ffmpeg (not
LeRobot): its metadata, and one episode at a time as numpy arrays.

Everything on disk is untrusted: ``info.json`` must name codebase_version "v3.0" and describe
its features; every path it leads to (data and video patterns, chunk and file indices) must
stay inside the dataset; an episode's rows must number its ``length``; its video frames are
decoded from ``videos/<key>/from_timestamp`` on, one per row, in order. Faults raise
``LeRobotFormatError`` naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_robot.lerobot_format import layout
from rvaf_robot.lerobot_format.errors import LeRobotFormatError
from rvaf_robot.lerobot_format.layout import Feature
from rvaf_robot.lerobot_format.tables import from_column, pyarrow_modules, read_table, task_texts
from rvaf_robot.lerobot_format.video import read_video_frames


@dataclass(frozen=True, eq=False)
class LeRobotEpisode:
    """One episode's rows: the requested features as (length, *shape) arrays."""

    index: int  # episode_index
    tasks: tuple[str, ...]  # its task texts (instructions)
    row: dict[str, Any]  # its row of meta/episodes
    values: dict[str, np.ndarray]  # feature key → (length, *shape); videos (length, H, W, 3) u8

    @property
    def length(self) -> int:
        return int(self.row["length"])


class LeRobotReader:
    """A LeRobotDataset v3.0 directory opened for reading (its metadata is checked here)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise LeRobotFormatError(f"{self.root}: no such directory")
        self.info = self._read_info()
        self.fps = float(self.info["fps"])
        self.features = self._read_features()
        self.tasks = task_texts(
            read_table(self.root / layout.TASKS_PATH, "the tasks"),
            str(self.root / layout.TASKS_PATH),
        )
        self.episodes = self._read_episodes()
        self._data_cache: tuple[Path, Any] | None = None

    # ------------------------------------------------------------------ metadata

    def _read_info(self) -> dict[str, Any]:
        path = self.root / layout.INFO_PATH
        if not path.is_file():
            raise LeRobotFormatError(f"{path}: missing: not a LeRobot dataset")
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise LeRobotFormatError(f"{path}: not valid JSON ({err})") from None
        if not isinstance(info, dict):
            raise LeRobotFormatError(f"{path}: must hold a JSON object")
        version = info.get("codebase_version")
        if version != layout.CODEBASE_VERSION:
            raise LeRobotFormatError(
                f"{path}: codebase_version {version!r}: this reader reads LeRobotDataset "
                f"{layout.CODEBASE_VERSION} only (convert an older one with LeRobot's "
                "convert_dataset_v21_to_v30 first)"
            )
        for key, kind in (
            ("fps", (int, float)),
            ("features", (dict,)),
            ("data_path", (str,)),
            ("total_episodes", (int,)),
        ):
            if not isinstance(info.get(key), kind) or isinstance(info.get(key), bool):
                raise LeRobotFormatError(
                    f"{path}: {key!r} must be {' or '.join(k.__name__ for k in kind)}, "
                    f"got {info.get(key)!r}"
                )
        if info["fps"] <= 0:
            raise LeRobotFormatError(f"{path}: fps must be positive, got {info['fps']}")
        return info

    def _read_features(self) -> dict[str, Feature]:
        features = {}
        for key, entry in self.info["features"].items():
            try:
                features[key] = Feature.from_json(key, entry)
            except (ValueError, TypeError) as err:
                raise LeRobotFormatError(f"{self.root / layout.INFO_PATH}: {err}") from None
        if any(f.dtype == "video" for f in features.values()) and not isinstance(
            self.info.get("video_path"), str
        ):
            raise LeRobotFormatError(
                f"{self.root / layout.INFO_PATH}: video features but no video_path pattern"
            )
        return features

    def _read_episodes(self) -> list[dict[str, Any]]:
        directory = self.root / "meta" / "episodes"
        paths = sorted(directory.glob("*/*.parquet"))
        if not paths:
            raise LeRobotFormatError(f"{directory}: no episode tables (chunk-*/file-*.parquet)")
        pa, _, _ = pyarrow_modules()
        tables = [read_table(p, "an episodes table") for p in paths]
        try:
            table = pa.concat_tables(tables, promote_options="permissive")
        except pa.ArrowException as err:
            raise LeRobotFormatError(f"{directory}: episode tables do not agree ({err})") from None
        needed = ["episode_index", "length", "data/chunk_index", "data/file_index"]
        needed += [
            f"videos/{key}/{column}"
            for key, feature in self.features.items()
            if feature.dtype == "video"
            for column in ("chunk_index", "file_index", "from_timestamp")
        ]
        missing = [c for c in needed if c not in table.column_names]
        if missing:
            raise LeRobotFormatError(f"{directory}: episode tables lack the columns {missing}")
        rows = sorted(table.to_pylist(), key=lambda r: r["episode_index"])
        if [r["episode_index"] for r in rows] != list(range(len(rows))):
            raise LeRobotFormatError(
                f"{directory}: episode_index must run 0…{len(rows) - 1} without gaps"
            )
        return rows

    def inside(self, relative: str) -> Path:
        """``root / relative``, refused if it would resolve outside the dataset."""
        path = (self.root / relative).resolve()
        if not path.is_relative_to(self.root.resolve()):
            raise LeRobotFormatError(f"{self.root}: {relative!r} leads outside the dataset")
        return path

    def data_file(self, row: dict[str, Any]) -> Path:
        return self.inside(
            self.info["data_path"].format(
                chunk_index=int(row["data/chunk_index"]), file_index=int(row["data/file_index"])
            )
        )

    def video_file(self, row: dict[str, Any], key: str) -> Path:
        return self.inside(
            self.info["video_path"].format(
                video_key=key,
                chunk_index=int(row[f"videos/{key}/chunk_index"]),
                file_index=int(row[f"videos/{key}/file_index"]),
            )
        )

    # ------------------------------------------------------------------ episodes

    def episode(self, index: int, keys: Sequence[str]) -> LeRobotEpisode:
        """Episode ``index`` with the features ``keys`` (videos decoded)."""
        row = self.episodes[index]
        length = int(row["length"])
        path = self.data_file(row)
        rows = self._episode_rows(path, index, length)
        values: dict[str, np.ndarray] = {}
        for key in keys:
            feature = self.features[key]
            if feature.dtype == "video":
                start = float(row[f"videos/{key}/from_timestamp"])
                path = self.video_file(row, key)
                size = (feature.shape[0], feature.shape[1])
                values[key] = read_video_frames(path, start, length, self.fps, size)
                continue
            if key not in rows.column_names:
                raise LeRobotFormatError(f"{path}: no column {key!r} (info.json lists it)")
            values[key] = from_column(
                rows.column(key), length, feature.element_shape, feature.numpy_dtype,
                f"{path}: column {key!r}",
            )  # fmt: skip
        tasks = row.get("tasks") or [self.tasks[int(t)] for t in self._task_indices(rows, path)]
        return LeRobotEpisode(index, tuple(str(t) for t in tasks), row, values)

    def _episode_rows(self, path: Path, index: int, length: int) -> Any:
        _, _, pc = pyarrow_modules()
        if self._data_cache is None or self._data_cache[0] != path:
            self._data_cache = (path, read_table(path, "a data file"))
        table = self._data_cache[1]
        for column in ("episode_index", "frame_index"):
            if column not in table.column_names:
                raise LeRobotFormatError(f"{path}: no {column!r} column")
        rows = table.filter(pc.equal(table.column("episode_index"), index))
        rows = rows.sort_by("frame_index")
        frame_index = from_column(
            rows.column("frame_index"), rows.num_rows, (), np.int64, str(path)
        )
        if rows.num_rows != length or not np.array_equal(frame_index, np.arange(length)):
            raise LeRobotFormatError(
                f"{path}: episode {index} has {rows.num_rows} rows with frame_index "
                f"{frame_index[:5].tolist()}…, its length is {length} (frames 0…{length - 1})"
            )
        return rows

    def _task_indices(self, rows: Any, path: Path) -> list[int]:
        if "task_index" not in rows.column_names:
            raise LeRobotFormatError(f"{path}: neither the episode's tasks nor task_index")
        indices = from_column(rows.column("task_index"), rows.num_rows, (), np.int64, str(path))
        unknown = sorted(set(indices.tolist()) - set(self.tasks))
        if unknown:
            raise LeRobotFormatError(f"{path}: task_index {unknown} not in meta/tasks.parquet")
        return list(dict.fromkeys(indices.tolist()))
