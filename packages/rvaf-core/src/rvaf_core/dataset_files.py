"""File-system helpers of the dataset writer: atomic publication, fsync, crash leftovers.

A file or directory is published by writing it under a temporary name beside its final place
(same directory, so same filesystem), fsyncing it, and renaming it into place; then the parent
directory is fsynced so that the rename itself survives a power cut. Temporary names are
``.tmp-<label>-<pid>-<random>``: readers skip every name starting with ``.``, and the pid tells
a later writer whether the process that made the entry is gone (then the entry is a crash
leftover and is deleted) or may still be writing it.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

from rvaf_core.dataset_format import TEMP_PREFIX, to_json_text


def temp_name(label: str, pid: int | None = None) -> str:
    """Name of a writer's temporary entry: ``.tmp-<label>-<pid>-<random>``."""
    return f"{TEMP_PREFIX}{label}-{os.getpid() if pid is None else pid}-{uuid.uuid4().hex[:8]}"


def remove_stale_temps(directory: Path) -> list[Path]:
    """Delete the temporary entries in ``directory`` left by writer processes that are gone.

    A live process's entries are kept: it may be writing now (parallel collection). On a
    filesystem shared between machines a pid may be alive by coincidence elsewhere; such a
    leftover is then kept, which costs disk space but no correctness (readers skip it).
    """
    removed = []
    if not directory.is_dir():
        return removed
    for entry in directory.iterdir():
        if not entry.name.startswith(TEMP_PREFIX):
            continue
        parts = entry.name[len(TEMP_PREFIX) :].rsplit("-", 2)
        if len(parts) != 3 or not parts[1].isdigit() or _process_alive(int(parts[1])):
            continue
        remove_tree(entry)
        removed.append(entry)
    return removed


def _process_alive(pid: int) -> bool:
    if pid <= 0:  # os.kill(0, …) would signal our own process group
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists but belongs to someone else
        return True
    return True


def remove_tree(path: Path) -> None:
    """Delete a file or a directory tree, if it is there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def write_file_synced(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file and fsync it, so a later rename publishes whole contents."""
    with open(path, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    """Make a rename or creation inside ``path`` durable (POSIX: fsync the directory)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # platforms that cannot open a directory (Windows): nothing to sync
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` in one step: temp file beside it, fsync, rename. A reader
    sees the old file or the new one, never a part."""
    temp = path.with_name(temp_name(path.name))
    try:
        write_file_synced(temp, data)
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_json_atomic(path: Path, data: object, what: str) -> None:
    """Replace ``path`` by ``data`` as JSON in one step (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, (to_json_text(data, what) + "\n").encode("utf-8"))
