"""Checks of a command's output path, made before the command creates or starts anything.

A command that fails half-way through must leave nothing it made behind: no empty
``dataset.json``, no directory tree made up to the level that could not be written, no robot
connected for a dataset that cannot take its episodes. So ``rvaf collect`` and
``rvaf calibrate`` look at their ``--out`` first: the nearest existing directory on the way must
accept a new entry (tried for real, as a temporary directory removed at once: permission bits
say nothing for root or on a read-only or virtual file system), and an existing dataset must be
one this run can resume. The dataset writer checks the same again when it opens the dataset;
these checks only move the refusal before the work.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from rvaf_core.dataset import DatasetError, DatasetInfo
from rvaf_core.dataset_format import DATASET_JSON, TEMP_PREFIX


class OutputPathError(ValueError):
    """An output path that cannot be written: the message names the option, the path and why."""


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(".")  # a relative path whose first component is missing: the working directory


def check_creatable_directory(directory: Path, option: str, *, given: Path | None = None) -> None:
    """``OutputPathError`` unless ``directory`` exists as a writable directory or can be made.

    ``given``: the path the user named, for the message, when ``directory`` is its parent."""
    directory = Path(directory)
    named = f"{option} {given if given is not None else directory}"
    existing = _nearest_existing(directory)
    if not existing.is_dir():
        if existing == directory and given is None:
            raise OutputPathError(f"{named} exists and is not a directory")
        raise OutputPathError(f"{named}: {existing} is not a directory")
    # A name the file system cannot hold would fail only after the directories above it were
    # made (mkdir -p stops at the first it cannot create), leaving them behind.
    try:
        longest = os.pathconf(existing, "PC_NAME_MAX")
    except (OSError, ValueError):
        longest = 255
    missing = directory.relative_to(existing).parts if directory != existing else ()
    for part in (*missing, *((given.name,) if given is not None else ())):
        if len(os.fsencode(part)) > longest:
            raise OutputPathError(
                f"{named}: the name {part[:20]!r}… is longer than the {longest} bytes the file "
                f"system allows"
            )
    try:
        # Named as the dataset writer names its temporary entries (.tmp-<label>-<pid>-<random>),
        # so that one left by a process killed in between is removed by the next writer there.
        prefix = f"{TEMP_PREFIX}write-check-{os.getpid()}-"
        os.rmdir(tempfile.mkdtemp(prefix=prefix, dir=existing))
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise OutputPathError(f"{named}: cannot write in {existing}: {reason}") from None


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
    info = DatasetInfo.read(info_path)  # the format version and the fields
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
