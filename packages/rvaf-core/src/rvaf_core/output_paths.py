"""Can this process create its output here? Asked before a command makes or starts anything.

A command that fails half-way must leave nothing behind (no empty ``dataset.json``, no
directory tree made up to the level that could not be written), so ``rvaf collect``,
``rvaf train``, ``rvaf eval`` and ``rvaf calibrate`` check their output path first. The check
is made for real, by creating and removing a temporary directory in the nearest existing
directory on the way: permission bits say nothing for root, or on a read-only or virtual file
system. The temporary directory is named like the writers' own (``.tmp-write-check-<pid>-…``),
so one left by a process killed in between is removed by the next writer there.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from rvaf_core.atomic_files import TEMP_PREFIX

DEFAULT_NAME_MAX = 255  # bytes per path component where the file system does not say


class UnwritablePathError(ValueError):
    """An output path where nothing can be created; the message says which part and why."""


def nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (the working directory for a relative path
    whose first component is missing)."""
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(".")


def check_creatable_directory(directory: Path, *, leaf: str | None = None) -> None:
    """``UnwritablePathError`` unless ``directory`` exists as a directory this process can create
    entries in, or can be made as one; ``leaf``: a name to be created inside it (a file), whose
    length is checked too."""
    directory = Path(directory)
    existing = nearest_existing(directory)
    if not existing.is_dir():
        if existing == directory and leaf is None:
            raise UnwritablePathError("exists and is not a directory")
        raise UnwritablePathError(f"{existing} is not a directory")
    # A name the file system cannot hold would fail only after the directories above it were
    # made (mkdir -p stops at the first it cannot create), leaving them behind.
    try:
        longest = os.pathconf(existing, "PC_NAME_MAX")
    except (OSError, ValueError):
        longest = DEFAULT_NAME_MAX
    missing = directory.relative_to(existing).parts if directory != existing else ()
    for part in (*missing, *((leaf,) if leaf is not None else ())):
        if len(os.fsencode(part)) > longest:
            raise UnwritablePathError(
                f"the name {part[:20]!r}… is longer than the {longest} bytes the file system allows"
            )
    try:
        os.rmdir(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}write-check-{os.getpid()}-", dir=existing))
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise UnwritablePathError(f"cannot write in {existing}: {reason}") from None
