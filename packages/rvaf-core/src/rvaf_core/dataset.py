"""The RVAF dataset format (version 2): one writer for sim and real recordings, one reader.

The format is specified in docs/ARCHITECTURE.md ("Dataset format (version 2)"); the code is
split by concern: ``dataset_format`` (layout, metadata, array schema, the listing of episodes),
``dataset_writer`` (atomic, resumable episode writing), ``dataset_reader`` (checked loading
and the training pairs); episodes are published by ``atomic_files`` and checked against their
``file_digests`` manifest. This module re-exports the six names a user of datasets needs
(below); the layout's names and helpers (``DATASET_JSON``, ``EPISODES_DIR``,
``episode_dir_name``, ``check_name``, ``check_arrays``) are imported from ``dataset_format``
itself.

    writer = DatasetWriter(root, creator=..., cameras=["front", "wrist"], image_size=(128, 128),
                           scene_bounds=(-0.3, -0.5, 0.6, 0.7, 0.5, 1.6),
                           tasks={"open_drawer": 3}, config={...})
    writer.write_episode("open_drawer", 0, instruction=..., variation=0, seed=7, source="sim",
                         success=True, frames=[...], keyframe_indices=[...],
                         keyframe_actions=[...])
    for observation, target in Dataset(root).samples("open_drawer", 0): ...
"""

from __future__ import annotations

from rvaf_core.dataset_format import FORMAT_VERSION, DatasetError, DatasetInfo
from rvaf_core.dataset_reader import Dataset, Episode
from rvaf_core.dataset_writer import DatasetWriter

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetError", "DatasetInfo", "DatasetWriter", "Episode"]
