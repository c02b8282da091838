"""The directory an export or import creates: refused if it holds anything, built beside its
final place and renamed into it whole (``rvaf_core.atomic_files``), so a failed or interrupted
run leaves nothing behind but a temporary directory that the next writer there deletes."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from rvaf_core.atomic_files import publish_directory, remove_stale_temps, staged_directory
from rvaf_robot.lerobot_format.errors import LeRobotFormatError


def check_new_directory(out: Path, what: str) -> None:
    """Refuse an ``out`` that is a file or a directory with entries in it."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise LeRobotFormatError(f"{out}: exists and is not a directory; {what} needs a new one")
    if out.is_dir():
        entries = sorted(e.name for e in out.iterdir())
        if entries:
            raise LeRobotFormatError(
                f"{out}: exists and is not empty ({entries[:5]}); refusing to write {what} "
                "into it: name a new or empty directory"
            )


@contextlib.contextmanager
def new_directory(out: Path, what: str) -> Iterator[Path]:
    """A staged directory beside ``out`` to build ``what`` in; published as ``out`` when the
    block ends without an exception, deleted when it raises."""
    check_new_directory(out, what)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(out.parent, out.name)
    with staged_directory(out) as staged:
        yield staged
        check_new_directory(out, what)  # again: someone may have written there meanwhile
        if out.is_dir():
            out.rmdir()  # empty (checked just now): the rename needs the name free
        try:
            publish_directory(staged, out, replace=False)
        except FileExistsError:
            raise LeRobotFormatError(f"{out}: created by someone else meanwhile") from None
