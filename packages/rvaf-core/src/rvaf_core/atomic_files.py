"""Atomic publication of files and directories, durable on disk, and recovery after a crash.

**Files** (``write_bytes_atomic``): written under a temporary name beside their final place
(same directory, so same filesystem), fsynced, renamed over it; then the parent directory is
fsynced so that the rename itself survives a power cut. A reader sees the old file or the new
one, never a part.

**Directories** (``staged_directory`` + ``publish_directory``; ``recover_directory``): POSIX
``rename`` cannot replace a non-empty directory, so replacing directory ``X`` takes several
renames inside its parent. Their names are fixed, so that what a crash leaves says exactly
where it stopped:

1. *stage*: the new contents are built in ``.tmp-X-<pid>-<random>``;
2. *commit*: every file and directory in it is fsynced, it is renamed to ``.new-X``, the
   parent is fsynced. From here on the new contents are the truth: recovery completes the
   replace, it never undoes it;
3. ``X``, if there, is renamed to ``.old-X``;
4. ``.new-X`` is renamed to ``X``, the parent fsynced;
5. ``.old-X`` is deleted.

What a crash leaves, and what ``recover_directory(X)`` (which every publication of ``X`` runs
first) does with it:

=====================================  ==================  ==================================
left on disk                           crashed in step     recovery
=====================================  ==================  ==================================
``.tmp-X-<pid>-…`` (its process gone)  1, 2                delete it; ``X`` is the old one
``.new-X`` and ``X``                   3 (or 2, just done) steps 3, 4, 5
``.new-X`` and ``.old-X``              4                   steps 4, 5
``.new-X`` alone                       2–4 (no old ``X``)  step 4
``X`` and ``.old-X``                   5                   step 5
``.old-X`` alone                       (cannot happen)     refused: ``RecoveryError``
=====================================  ==================  ==================================

An *error* (an exception, not a crash) in steps 2–4 is rolled back instead, so that a call that
raises has changed nothing. Steps 2–5 and every recovery run under an exclusive ``flock`` on
the parent directory: writers in several processes (parallel collection into one task
directory) never "recover" a replace that another live process is in the middle of, and the
lock dies with its process, so a crashed writer never leaves it held.

Temporary names are ``.tmp-<label>-<pid>-<random>``: readers skip every name that starts with
``.``, and the pid tells a later writer whether the process that made the entry is gone (then it
is a crash leftover and is deleted) or may still be writing it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no flock; one writer per directory is then the caller's rule
    fcntl = None  # type: ignore[assignment]  # the module is absent; callers test for None

logger = logging.getLogger(__name__)

TEMP_PREFIX = ".tmp-"
NEW_PREFIX = ".new-"
OLD_PREFIX = ".old-"


class RecoveryError(OSError):
    """A directory's intermediate entries are in a state the replace protocol cannot leave."""


def temp_name(label: str, pid: int | None = None) -> str:
    """Name of a writer's temporary entry: ``.tmp-<label>-<pid>-<random>``."""
    return f"{TEMP_PREFIX}{label}-{os.getpid() if pid is None else pid}-{uuid.uuid4().hex[:8]}"


def _temp_owner(name: str) -> tuple[str, int] | None:
    """(label, pid) of a temporary entry's name, None for any other name."""
    if not name.startswith(TEMP_PREFIX):
        return None
    parts = name[len(TEMP_PREFIX) :].rsplit("-", 2)
    if len(parts) != 3 or not parts[1].isdigit():
        return None
    return parts[0], int(parts[1])


def remove_stale_temps(directory: Path, label: str | None = None) -> list[Path]:
    """Delete the temporary entries in ``directory`` (of ``label`` only, if given) left by
    writer processes that are gone.

    A live process's entries are kept: it may be writing now (parallel collection). On a
    filesystem shared between machines a pid may be alive by coincidence elsewhere; such a
    leftover is then kept, which costs disk space but no correctness (readers skip it).
    """
    removed: list[Path] = []
    if not directory.is_dir():
        return removed
    for entry in directory.iterdir():
        owner = _temp_owner(entry.name)
        if owner is None or (label is not None and owner[0] != label):
            continue
        if process_alive(owner[1]):
            continue
        remove_tree(entry)
        removed.append(entry)
    if removed:
        logger.info("removed %d leftovers of crashed writers in %s", len(removed), directory)
    return removed


def process_alive(pid: int) -> bool:
    """Whether a process with id ``pid`` exists (on this machine)."""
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
    """Delete a file or a directory tree, if it is there (a symlink itself, never its target)."""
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


def fsync_tree(root: Path) -> None:
    """fsync every regular file and directory under ``root`` (symlinks are not followed).

    Run before a staged directory is committed, so that whatever wrote its files (safetensors,
    ``Path.write_text``) need not have synced them itself.
    """
    for directory, _, files in os.walk(root, topdown=False):
        for name in files:
            path = os.path.join(directory, name)
            if not stat.S_ISREG(os.lstat(path).st_mode):
                continue
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(Path(directory))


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


def json_text(data: object, what: str) -> str:
    """Strict JSON text of ``data`` (no NaN, no arbitrary objects), or ``ValueError`` naming
    ``what``."""
    try:
        return json.dumps(data, indent=2, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} is not JSON-serialisable: {err}") from err


def write_json_atomic(path: Path, data: object, what: str) -> None:
    """Replace ``path`` by ``data`` as JSON in one step (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, (json_text(data, what) + "\n").encode("utf-8"))


# --- directories --------------------------------------------------------------------------


def new_path(final: Path) -> Path:
    """Where a committed replacement of ``final`` waits to be moved in: ``.new-<name>``."""
    return final.with_name(NEW_PREFIX + final.name)


def old_path(final: Path) -> Path:
    """Where ``final`` is moved aside while its replacement is moved in: ``.old-<name>``."""
    return final.with_name(OLD_PREFIX + final.name)


def pending_names(directory: Path) -> list[str]:
    """Names in ``directory`` whose replace a crash interrupted (their ``.new-``/``.old-``
    entries are there), sorted."""
    if not directory.is_dir():
        return []
    names = set()
    for entry in directory.iterdir():
        for prefix in (NEW_PREFIX, OLD_PREFIX):
            if entry.name.startswith(prefix) and len(entry.name) > len(prefix):
                names.add(entry.name[len(prefix) :])
    return sorted(names)


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``directory`` (flock on the directory itself)."""
    if fcntl is None:
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as err:
            # NFS emulates flock with byte-range locks, which a directory opened read-only
            # cannot take: go on unlocked (one writer per directory is then the caller's rule).
            logger.debug("%s: no lock (%s)", directory, err)
        yield  # closing the descriptor below releases the lock
    finally:
        os.close(fd)


@contextlib.contextmanager
def staged_directory(final: Path) -> Iterator[Path]:
    """A new empty directory beside ``final`` to build its next contents in (step 1).

    Hand it to :func:`publish_directory` inside the ``with`` block. If the block raises (or
    is interrupted), the staged directory is deleted; after a crash it is a leftover of a dead
    process, which the next writer in that directory deletes.
    """
    final = Path(final)
    staged = final.parent / temp_name(final.name)
    staged.mkdir()
    try:
        yield staged
    except BaseException:
        remove_tree(staged)
        raise


def publish_directory(staged: Path, final: Path, *, replace: bool) -> None:
    """Move the directory ``staged`` (from :func:`staged_directory`) to ``final`` (steps 2–5).

    ``final`` is first recovered from an earlier interrupted replace. If it then exists,
    ``replace=False`` raises ``FileExistsError`` and leaves it untouched. On return the new
    contents are durable under ``final``.
    """
    staged, final = Path(staged), Path(final)
    parent = final.parent
    fsync_tree(staged)
    new, old = new_path(final), old_path(final)
    with _locked(parent):
        _recover_locked(final)
        if final.exists() and not replace:
            raise FileExistsError(17, "already exists", str(final))
        try:
            os.rename(staged, new)  # step 2: commit
            fsync_dir(parent)
            if final.exists():
                os.rename(final, old)  # step 3
            os.rename(new, final)  # step 4
        except Exception:
            _roll_back(final)
            raise
        fsync_dir(parent)  # the replace has happened: an error here is about durability only
        _delete_old(old)  # step 5


def _roll_back(final: Path) -> None:
    """After an error (not a crash) in steps 2–4: put the old ``final`` back, drop the new one.

    Best effort: if this fails too, what is left is a state that recovery completes forward.
    """
    new, old = new_path(final), old_path(final)
    try:
        if old.exists() and not final.exists():
            os.rename(old, final)
        remove_tree(new)
        fsync_dir(final.parent)
    except OSError as err:
        logger.warning(
            "%s: could not roll back a failed replace (%s); the next writer completes it",
            final,
            err,
        )


def _delete_old(old: Path) -> None:
    # The replace has happened; a failure to delete what it replaced is litter, not an error
    # of the publication (the next recovery of this name deletes it).
    try:
        remove_tree(old)
    except OSError as err:
        logger.warning("%s: could not delete the replaced directory: %s", old, err)


def recover_directory(final: Path) -> str | None:
    """Bring ``final`` back from whatever an interrupted replace left (the table above).

    Returns what was done (for a log line), None if nothing was pending. ``RecoveryError``
    for a state the protocol cannot leave; a missing parent directory is not an error.
    """
    final = Path(final)
    if not final.parent.is_dir():
        return None
    with _locked(final.parent):
        return _recover_locked(final)


def recover_all(directory: Path) -> list[str]:
    """Recover every name in ``directory`` with a pending replace, and delete the temporary
    entries of writers that are gone; returns what was done."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    done = []
    with _locked(directory):
        for name in pending_names(directory):
            action = _recover_locked(directory / name)
            if action is not None:
                done.append(action)
    remove_stale_temps(directory)
    return done


def _recover_locked(final: Path) -> str | None:
    """:func:`recover_directory` for a caller that holds the parent's lock."""
    new, old = new_path(final), old_path(final)
    remove_stale_temps(final.parent, label=final.name)
    for entry in (new, old):
        if os.path.lexists(entry) and (entry.is_symlink() or not entry.is_dir()):
            raise RecoveryError(
                f"{entry}: expected a directory left by an interrupted replace of {final.name}, "
                "found something else; move it away"
            )
    has_new, has_old, has_final = new.exists(), old.exists(), os.path.lexists(final)
    if has_new:
        # Committed: the new contents win. An .old- beside it is litter of an earlier replace
        # (it was already replaced by what is now under the final name).
        if has_old and has_final:
            remove_tree(old)
        if has_final:
            os.rename(final, old)
        os.rename(new, final)
        fsync_dir(final.parent)
        _delete_old(old)
        action = f"{final}: completed an interrupted replace"
    elif has_old:
        if not has_final:
            raise RecoveryError(
                f"{final} is missing and {old.name} is there: not a state an interrupted "
                f"replace leaves (was {final.name} deleted?). Inspect {old} and rename it to "
                f"{final.name} to restore it"
            )
        _delete_old(old)
        action = f"{final}: deleted the directory an interrupted replace left behind"
    else:
        return None
    logger.warning("%s", action)
    return action
