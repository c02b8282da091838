"""Checks of a command's output path, made before the command creates or starts anything.

A command that fails half-way through must leave nothing it made behind: no empty
``dataset.json``, no directory tree made up to the level that could not be written, no robot
connected for a dataset that cannot take its episodes. So ``rvaf collect`` and
``rvaf calibrate`` look at their ``--out`` first: it must be creatable
(``rvaf_core.output_paths``), and an existing dataset must be one this run can resume. The
dataset writer checks the same again when it opens the dataset; these checks only move the
refusal before the work, and name the option.
"""

from __future__ import annotations

import os
from pathlib import Path

from rvaf_core import output_paths
from rvaf_core.dataset import FORMAT_VERSION, DatasetError, DatasetInfo
from rvaf_core.dataset_format import DATASET_JSON, TEMP_PREFIX


class OutputPathError(ValueError):
    """An output path that cannot be written: the message names the option, the path and why."""


def check_creatable_directory(directory: Path, option: str, *, given: Path | None = None) -> None:
    """``OutputPathError`` unless ``directory`` exists as a writable directory or can be made.

    ``given``: the path the user named, for the message, when ``directory`` is its parent."""
    try:
        output_paths.check_creatable_directory(
            Path(directory), leaf=None if given is None else given.name
        )
    except output_paths.UnwritablePathError as error:
        raise OutputPathError(
            f"{option} {given if given is not None else directory}: {error}"
        ) from None


def check_output_file(path: Path, option: str) -> None:
    """``OutputPathError`` unless a file can be written at ``path`` (its directory made)."""
    path = Path(path)
    if os.path.isdir(path):  # not Path.is_dir: it raises for a name too long to look up
        raise OutputPathError(f"{option} {path} is a directory; give the file to write")
    check_creatable_directory(path.parent, option, given=path)


def check_dataset_output(
    out: Path,
    *,
    cameras: tuple[str, ...] | None,
    image_size: tuple[int, int] | None = None,
    option: str = "--out",
) -> None:
    """Refuse, before anything is recorded, an ``out`` the dataset writer would refuse later.

    ``out`` must be creatable; if it exists, it is an empty directory or a dataset of this
    format version recorded with ``cameras`` (in this order) at ``image_size`` (H, W), either
    of them ``None`` when not known yet. ``DatasetError`` for a dataset that cannot be resumed,
    ``OutputPathError`` for a path that cannot be written.
    """
    out = Path(out)
    check_creatable_directory(out, option)
    if not out.exists():
        return
    info_path = out / DATASET_JSON
    if not info_path.exists():
        foreign = sorted(e.name for e in out.iterdir() if not e.name.startswith(TEMP_PREFIX))
        if foreign:
            shown = ", ".join(foreign[:5]) + (", …" if len(foreign) > 5 else "")
            raise DatasetError(
                f"{option} {out} is not a dataset (no {DATASET_JSON}) and not empty ({shown}); "
                "refusing to write into it"
            )
        return
    info = DatasetInfo.read(info_path)  # a version it reads, and the fields
    if info.format_version != FORMAT_VERSION:
        raise DatasetError(
            f"{option} {out}: cannot resume: the dataset has format version "
            f"{info.format_version}, this run writes version {FORMAT_VERSION}; collect into a "
            "new directory"
        )
    if cameras is not None and tuple(cameras) != info.cameras:
        raise DatasetError(
            f"{option} {out}: cannot resume: the dataset was recorded with cameras "
            f"{list(info.cameras)}, this run records {list(cameras)}"
        )
    if image_size is not None and tuple(image_size) != info.image_size:
        raise DatasetError(
            f"{option} {out}: cannot resume: the dataset's images are {info.image_size} (H, W), "
            f"this run's are {tuple(image_size)}"
        )
