"""Per-file SHA-256 digests of a directory (its ``manifest.json``), and careful file reading.

A directory that is written whole and read much later (a dataset episode, a checkpoint) gets a
manifest as the last file written into its staged directory: the size and SHA-256 of every
other file. Readers check every file they read against it, so a bit flip in images, actions or
weights is an error naming the file instead of a silently different demonstration or model.
The manifest is JSON:

    {"format": "rvaf-file-digests", "version": 1, "algorithm": "sha256",
     "files": {"arrays.safetensors": {"size": 1445856, "sha256": "<64 hex digits>"}, ...}}

``read_regular_file`` is how such files are read: it refuses what is not a regular file (a
device such as ``/dev/zero``, a FIFO, a directory) before reading a byte, and a path that
resolves (through symlinks) outside the tree it must stay in.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from rvaf_core.atomic_files import json_text, write_file_synced

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "rvaf-file-digests"
MANIFEST_VERSION = 1
_SHA256 = re.compile(r"[0-9a-f]{64}")
_CHUNK = 1 << 20


class IntegrityError(ValueError):
    """A file that is missing, not a regular file, outside its tree, or not what its manifest
    recorded; the message starts with the file's path."""


@dataclass(frozen=True)
class FileDigest:
    size: int  # bytes
    sha256: str  # 64 lowercase hex digits

    @classmethod
    def of(cls, data: bytes) -> FileDigest:
        return cls(len(data), hashlib.sha256(data).hexdigest())

    @classmethod
    def of_file(cls, path: Path) -> FileDigest:
        digest, size = hashlib.sha256(), 0
        with open(path, "rb") as f:
            while chunk := f.read(_CHUNK):
                digest.update(chunk)
                size += len(chunk)
        return cls(size, digest.hexdigest())


@dataclass(frozen=True)
class Manifest:
    """The digests recorded in ``directory / manifest.json``."""

    directory: Path
    files: Mapping[str, FileDigest]

    def read(self, name: str, *, within: Path | None = None) -> bytes:
        """The bytes of file ``name`` of the directory, checked against its digest."""
        path = self.directory / name
        if name not in self.files:
            raise IntegrityError(f"{path}: not listed in {MANIFEST_FILE}, so it cannot be checked")
        data = read_regular_file(path, within=within)
        check_digest(path, data, self.files[name])
        return data


def check_digest(path: Path, data: bytes, expected: FileDigest) -> None:
    """``IntegrityError`` unless ``data`` (the contents of ``path``) has the ``expected`` digest."""
    if len(data) != expected.size:
        raise IntegrityError(
            f"{path}: {len(data)} bytes, but {MANIFEST_FILE} records {expected.size}: the file "
            "was truncated or changed after it was written"
        )
    actual = hashlib.sha256(data).hexdigest()
    if actual != expected.sha256:
        raise IntegrityError(
            f"{path}: SHA-256 {actual[:16]}… differs from the {expected.sha256[:16]}… recorded in "
            f"{MANIFEST_FILE}: the file was changed or corrupted after it was written"
        )


def write_manifest(directory: Path, names: Iterable[str]) -> dict[str, FileDigest]:
    """Record the digests of the files ``names`` of ``directory`` in its (new) manifest.

    Written into a directory that is then published whole (``atomic_files``), so the manifest
    needs no atomic replace of its own; it is fsynced like the files it describes.
    """
    directory = Path(directory)
    files = {name: FileDigest.of_file(directory / _plain_name(name)) for name in sorted(names)}
    record = {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "algorithm": "sha256",
        "files": {name: {"size": d.size, "sha256": d.sha256} for name, d in files.items()},
    }
    write_file_synced(directory / MANIFEST_FILE, (json_text(record, MANIFEST_FILE) + "\n").encode())
    return files


def read_manifest(directory: Path, *, within: Path | None = None) -> Manifest:
    """The manifest of ``directory``, checked field by field; ``IntegrityError`` names it."""
    path = Path(directory) / MANIFEST_FILE
    try:
        record = json.loads(read_regular_file(path, within=within).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise IntegrityError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(record, dict):
        raise IntegrityError(f"{path}: expected a JSON object, got {type(record).__name__}")
    if record.get("format") != MANIFEST_FORMAT or record.get("version") != MANIFEST_VERSION:
        raise IntegrityError(
            f"{path}: format {record.get('format')!r} version {record.get('version')!r}; this "
            f"reader reads {MANIFEST_FORMAT!r} version {MANIFEST_VERSION}"
        )
    if record.get("algorithm") != "sha256":
        raise IntegrityError(f"{path}: algorithm {record.get('algorithm')!r}, expected 'sha256'")
    entries = record.get("files")
    if not isinstance(entries, dict):
        raise IntegrityError(f"{path}: 'files' must be an object of file name → digest")
    files = {}
    for name, entry in entries.items():
        if not isinstance(entry, dict):
            raise IntegrityError(f"{path}: entry {name!r} must be an object, got {entry!r}")
        size, sha = entry.get("size"), entry.get("sha256")
        if (
            not _is_plain_name(name)
            or not isinstance(size, int)
            or isinstance(size, bool)
            or size < 0
            or not isinstance(sha, str)
            or not _SHA256.fullmatch(sha)
        ):
            raise IntegrityError(
                f"{path}: entry {name!r} must be a file name with an integer 'size' ≥ 0 and a "
                f"64-hex-digit 'sha256', got {entry!r}"
            )
        files[name] = FileDigest(size, sha)
    return Manifest(Path(directory), files)


def read_regular_file(path: Path, *, within: Path | None = None) -> bytes:
    """The whole contents of the regular file ``path``.

    ``IntegrityError`` if it is missing, is not a regular file (checked before reading, so a
    device such as ``/dev/zero`` is never read), cannot be read, or, with ``within``, resolves
    through symlinks to a place outside the directory ``within``.
    """
    path = Path(path)
    real = Path(os.path.realpath(path))
    if within is not None:
        root = Path(os.path.realpath(within))
        if real != root and root not in real.parents:
            raise IntegrityError(f"{path}: resolves to {real}, outside {root}; refusing to read it")
    try:
        mode = os.stat(real).st_mode
    except FileNotFoundError:
        raise IntegrityError(f"{path}: missing file") from None
    except OSError as err:
        raise IntegrityError(f"{path}: cannot be read: {err.strerror or err}") from None
    if not stat.S_ISREG(mode):
        raise IntegrityError(f"{path}: not a regular file ({_kind(mode)}); refusing to read it")
    try:
        # O_NONBLOCK: should the entry have become a FIFO since the check, open does not hang.
        fd = os.open(real, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # what was opened is what counts
                raise IntegrityError(f"{path}: not a regular file; refusing to read it")
            return f.read()
    except OSError as err:
        raise IntegrityError(f"{path}: cannot be read: {err.strerror or err}") from None


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a file"


def _is_plain_name(name: object) -> bool:
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and "\\" not in name
    )


def _plain_name(name: str) -> str:
    if not _is_plain_name(name):
        raise ValueError(f"{name!r} is not a plain file name")
    return name
