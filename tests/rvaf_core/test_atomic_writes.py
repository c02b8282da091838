"""Atomic file replacement: a reader sees the old content or the new one, never a part."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rvaf_core import atomic_files
from rvaf_core.atomic_files import write_bytes_atomic, write_json_atomic


def test_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "table.md"
    target.write_text("old")
    write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "ablation.json"
    write_json_atomic(target, {"rows": 1}, "table")

    def disk_full(path: Path, data: bytes) -> None:
        path.write_bytes(data[:3])  # a partial temporary, then the failure
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic_files, "write_file_synced", disk_full)
    with pytest.raises(OSError, match="No space left"):
        write_json_atomic(target, {"rows": 2}, "table")
    assert json.loads(target.read_text()) == {"rows": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ablation.json"]
