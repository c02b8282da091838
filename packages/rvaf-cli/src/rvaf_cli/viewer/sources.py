"""What a path given to ``rvaf view`` holds: a dataset (``dataset.json``, rvaf_core's format)
or an evaluation directory (``results.json``, written by ``rvaf eval`` and ``rvaf quickstart``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rvaf_core.dataset_format import DATASET_JSON

RESULTS_JSON = "results.json"  # rvaf_sim.evaluation.EvalReport.write
SourceKind = Literal["dataset", "evaluation"]


class ViewSourceError(ValueError):
    """A path that is neither a dataset nor an evaluation directory."""


@dataclass(frozen=True)
class ViewSource:
    """A path and what it holds."""

    kind: SourceKind
    path: Path  # the directory


def identify_source(path: Path) -> ViewSource:
    """The kind of ``path``: a directory holding ``dataset.json`` or ``results.json``.

    A path to one of those two files is taken as its directory."""
    path = Path(path)
    if path.is_file() and path.name in (DATASET_JSON, RESULTS_JSON):
        path = path.parent
    if not path.is_dir():
        raise ViewSourceError(f"{path}: no such directory")
    has_dataset = (path / DATASET_JSON).is_file()
    has_results = (path / RESULTS_JSON).is_file()
    if has_dataset and has_results:
        raise ViewSourceError(
            f"{path}: holds both {DATASET_JSON} and {RESULTS_JSON}; give the dataset or the "
            "evaluation directory, not a directory that is both"
        )
    if has_dataset:
        return ViewSource("dataset", path)
    if has_results:
        return ViewSource("evaluation", path)
    raise ViewSourceError(
        f"{path}: not a dataset (no {DATASET_JSON}) and not an evaluation directory "
        f"(no {RESULTS_JSON}, which rvaf eval and rvaf quickstart write)"
    )


class ViewSelectionError(ValueError):
    """``--task`` or ``--episode`` names something the dataset or evaluation does not hold."""
