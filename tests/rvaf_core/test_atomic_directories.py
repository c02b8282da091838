"""The directory replace protocol of ``rvaf_core.atomic_files``: a crash at every step leaves a
state that ``recover_directory`` brings back to one whole directory (the new one once the
commit rename happened, else the old one) without litter; an error rolls back; files and
directories are fsynced before the commit."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rvaf_core import atomic_files
from rvaf_core.atomic_files import (
    RecoveryError,
    new_path,
    old_path,
    publish_directory,
    recover_all,
    recover_directory,
    staged_directory,
    temp_name,
)


class Crash(BaseException):
    """A kill -9 at this point: no exception handler of the code under test runs."""


def _tree(directory: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(directory.iterdir())}


def _publish(final: Path, contents: str, *, replace: bool = True) -> None:
    with staged_directory(final) as staged:
        (staged / "a.txt").write_text(contents)
        (staged / "b.txt").write_text(contents * 2)
        publish_directory(staged, final, replace=replace)


def _crash_at_rename(monkeypatch: pytest.MonkeyPatch, k: int) -> None:
    """Make the k-th ``os.rename`` from now on crash before it happens (then rename works)."""
    real, calls = os.rename, []

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        calls.append(dst)
        if len(calls) == k:
            raise Crash(f"rename {k}")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


# (renames done before the crash, contents recovery must give): a replace renames
# staged → .new (the commit), X → .old, .new → X.
REPLACE_CRASHES = {
    "before the commit": (1, "old"),
    "committed, old not moved aside": (2, "new"),
    "old moved aside, new not moved in": (3, "new"),
}


@pytest.mark.parametrize("case", list(REPLACE_CRASHES))
def test_a_crash_in_a_replace_is_recovered(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, case: str
) -> None:
    final = tmp_path / "ckpt"
    _publish(final, "old")
    k, expected = REPLACE_CRASHES[case]
    _crash_at_rename(monkeypatch, k)
    with pytest.raises(Crash):
        _publish(final, "new")
    monkeypatch.undo()
    if k >= 2:  # committed: the new contents wait under .new-ckpt
        assert new_path(final).is_dir()
    if k == 3:  # the state: the final name is missing, the old one aside
        assert not final.exists()
        assert old_path(final).is_dir()

    action = recover_directory(final)
    assert _tree(final) == {"a.txt": expected, "b.txt": expected * 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    assert (action is None) == (k == 1)
    assert recover_directory(final) is None  # nothing left to do


def test_a_crash_while_deleting_the_old_directory_is_recovered(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    final = tmp_path / "episode"
    _publish(final, "old")
    real = shutil.rmtree

    def rmtree_crash(path: os.PathLike[str], *args: object, **kwargs: object) -> None:
        (Path(path) / "a.txt").unlink()  # half deleted
        raise Crash("rmtree")

    monkeypatch.setattr(shutil, "rmtree", rmtree_crash)
    with pytest.raises(Crash):
        _publish(final, "new")
    monkeypatch.setattr(shutil, "rmtree", real)
    assert _tree(old_path(final)) == {"b.txt": "oldold"}
    recover_directory(final)
    assert _tree(final) == {"a.txt": "new", "b.txt": "newnew"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode"]


@pytest.mark.parametrize("k", [1, 2], ids=["before the commit", "committed, not moved in"])
def test_a_crash_in_a_first_publish_is_recovered(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, k: int
) -> None:
    final = tmp_path / "000003"
    _crash_at_rename(monkeypatch, k)
    with pytest.raises(Crash):
        _publish(final, "new")
    monkeypatch.undo()
    recover_directory(final)
    if k == 1:
        assert not final.exists()
    else:
        assert _tree(final) == {"a.txt": "new", "b.txt": "newnew"}
    assert sorted(p.name for p in tmp_path.iterdir()) == (["000003"] if k == 2 else [])


def test_a_dead_writers_staged_directory_is_deleted(tmp_path: Path) -> None:
    final = tmp_path / "ckpt"
    _publish(final, "old")
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    leftover = tmp_path / temp_name("ckpt", pid=child.pid)  # a writer that is gone
    leftover.mkdir()
    (leftover / "a.txt").write_text("half")
    live = tmp_path / temp_name("ckpt")  # this process: maybe still writing, kept
    live.mkdir()
    recover_directory(final)
    assert not leftover.exists()
    assert live.exists()
    assert _tree(final) == {"a.txt": "old", "b.txt": "oldold"}


@pytest.mark.parametrize("k", [1, 2, 3], ids=["commit", "old aside", "new in"])
def test_an_error_rolls_the_replace_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, k: int
) -> None:
    final = tmp_path / "ckpt"
    _publish(final, "old")
    real, calls = os.rename, []

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        calls.append(dst)
        if len(calls) == k:
            raise OSError(5, "Input/output error")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError, match="Input/output error"):
        _publish(final, "new")
    monkeypatch.undo()
    assert _tree(final) == {"a.txt": "old", "b.txt": "oldold"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_without_replace_an_existing_directory_is_kept(tmp_path: Path) -> None:
    final = tmp_path / "000000"
    _publish(final, "old")
    with pytest.raises(FileExistsError):
        _publish(final, "new", replace=False)
    assert _tree(final) == {"a.txt": "old", "b.txt": "oldold"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000"]


def test_an_old_directory_alone_is_refused_not_guessed(tmp_path: Path) -> None:
    final = tmp_path / "ckpt"
    old_path(final).mkdir()
    with pytest.raises(RecoveryError, match=r"ckpt is missing and \.old-ckpt is there"):
        recover_directory(final)
    assert old_path(final).is_dir()  # left for the user to inspect


def test_recover_all_completes_every_pending_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("000000", "000001"):
        _publish(tmp_path / name, "old")
        _crash_at_rename(monkeypatch, 3)
        with pytest.raises(Crash):
            _publish(tmp_path / name, "new")
        monkeypatch.undo()
    assert len(recover_all(tmp_path)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000", "000001"]
    assert _tree(tmp_path / "000001") == {"a.txt": "new", "b.txt": "newnew"}


def test_every_file_and_the_parent_are_synced_before_the_commit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[str] = []
    real_fsync, real_rename = os.fsync, os.rename

    def fsync(fd: int) -> None:
        events.append("fsync " + os.path.basename(os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        events.append("rename " + Path(dst).name)
        real_rename(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "rename", rename)
    _publish(tmp_path / "ckpt", "one")
    commit = events.index("rename .new-ckpt")
    synced = {e.split(" ", 1)[1] for e in events[:commit] if e.startswith("fsync")}
    assert {"a.txt", "b.txt"} <= synced
    assert any(name.startswith(".tmp-ckpt-") for name in synced)  # the staged directory
    assert events[commit + 1] == f"fsync {tmp_path.name}"  # the commit made durable
    assert events[-1] == f"fsync {tmp_path.name}"  # and the move into place


def test_recovery_waits_for_a_live_writer_in_the_same_directory(tmp_path: Path) -> None:
    """A writer between its commit and its move into place holds the directory's lock, so a
    recovery by another writer (parallel collection) cannot take its .new- entry from it."""
    if atomic_files.fcntl is None:
        pytest.skip("no flock on this platform")
    final = tmp_path / "000004"
    new_path(final).mkdir()  # what a live writer has just committed
    finished = threading.Event()
    with atomic_files._locked(tmp_path):
        worker = threading.Thread(target=lambda: (recover_directory(final), finished.set()))
        worker.start()
        time.sleep(0.2)
        assert not finished.is_set()  # blocked on the lock
        os.rename(new_path(final), final)  # the live writer completes its own replace
    worker.join(5)
    assert finished.is_set()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000004"]
