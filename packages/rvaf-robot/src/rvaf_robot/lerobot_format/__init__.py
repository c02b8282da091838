"""LeRobotDataset v3.0 out and in: ``rvaf export lerobot`` and ``rvaf import lerobot``
(docs/ARCHITECTURE.md, "LeRobot datasets out and in").

Needs the ``lerobot`` extra (pyarrow for the parquet tables, imageio-ffmpeg for the mp4
videos), imported only when a dataset is written or read, so this package imports without it
and a call without it raises ``rvaf_robot.extras.MissingExtraError``. LeRobot itself is not
needed: its reader is checked against these files in ``interop/lerobot``.

* ``layout``: the v3.0 paths, sizes and the feature table;
* ``tables``: numpy arrays to and from parquet columns; ``video``: the codec (lossless
  H.264 RGB), encoding and decoding; ``stats``: ``meta/stats.json``;
* ``writer``: ``export_lerobot``; ``reader``: ``LeRobotReader`` (any v3.0 dataset);
  ``importer``: ``import_lerobot``, which refuses a dataset without depth, camera parameters,
  tool pose or gripper (``MissingFeaturesError``);
* ``errors``, ``output_directory``: what is refused, and the atomic output directory.
"""

from rvaf_robot.lerobot_format.errors import LeRobotFormatError, MissingFeaturesError
from rvaf_robot.lerobot_format.importer import ImportSummary, import_lerobot
from rvaf_robot.lerobot_format.writer import ExportSummary, export_lerobot

__all__ = [
    "ExportSummary",
    "ImportSummary",
    "LeRobotFormatError",
    "MissingFeaturesError",
    "export_lerobot",
    "import_lerobot",
]
