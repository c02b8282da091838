"""The atomic file helpers under their former name: they now live in ``rvaf_core.atomic_files``.

They are not specific to datasets (checkpoints, evaluation results and calibration files use
them too), so new code imports ``rvaf_core.atomic_files``; this module keeps the importers that
still use the old name working.
"""

from __future__ import annotations

from rvaf_core.atomic_files import (
    fsync_dir,
    remove_stale_temps,
    remove_tree,
    temp_name,
    write_bytes_atomic,
    write_file_synced,
    write_json_atomic,
)

__all__ = [
    "fsync_dir",
    "remove_stale_temps",
    "remove_tree",
    "temp_name",
    "write_bytes_atomic",
    "write_file_synced",
    "write_json_atomic",
]
