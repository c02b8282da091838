"""Shared contracts of RVAF, with numpy (and safetensors) as their only dependencies.

Every package that hands data to another one speaks through what is defined here, so that the
robot computer needs no torch and a training cluster needs no Zenoh or CAN
(``docs/ARCHITECTURE.md`` at the repository root):

* ``types``: ``Observation``, ``CameraFrame``, ``KeyframeAction``, checked on construction;
* ``cameras``: ``CameraParams`` and the pixel ↔ base-frame geometry of RGB-D images;
* ``geometry``: quaternions, Euler angles and rigid transforms in one convention, and
  ``check_rigid_transform``, the one rigid-transform check;
* ``policy``: the ``Policy`` protocol (``reset``, ``predict``) that simulation and robot run;
* ``keyframes``, ``keyframe_merging``: the PerAct keyframe heuristic and merging repeated stops;
* ``dataset`` (with ``dataset_format``, ``dataset_writer``, ``dataset_reader``): the dataset
  format, its one writer and its checked reader;
* ``atomic_files``, ``file_digests``, ``output_paths``: crash-safe publication of files and
  directories, SHA-256 manifests, and whether an output path can be written;
* ``wire``: the binary frame codec of the bridge (numpy arrays, no pickle);
* ``seeds``: disjoint training and evaluation episode seeds.
"""

import importlib.metadata

__version__ = importlib.metadata.version("rvaf-core")
