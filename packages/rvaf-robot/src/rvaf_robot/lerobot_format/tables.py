"""Numpy arrays to and from the parquet columns of a LeRobot dataset (pyarrow, extra ``lerobot``).

A per-frame array of shape (N, *shape) is one column: scalars as a plain column, vectors and
matrices as nested fixed-size lists (``fixed_size_list<fixed_size_list<float64>[3]>[3]`` for
(3, 3)). LeRobot reads them through Hugging Face ``datasets``, whose ``Sequence`` and
``Array2D`` features accept that layout. When reading, any nesting of lists, fixed-size lists
and ``datasets``' array extension types is flattened and reshaped to the feature's shape.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from rvaf_robot.extras import MissingExtraError
from rvaf_robot.lerobot_format.errors import LeRobotFormatError


def pyarrow_modules() -> tuple[ModuleType, ModuleType, ModuleType]:
    """``pyarrow``, ``pyarrow.parquet`` and ``pyarrow.compute``, or ``MissingExtraError``."""
    try:
        # pyarrow ships no type information
        import pyarrow as pa  # type: ignore[import-untyped]
        import pyarrow.compute as pc  # type: ignore[import-untyped]
        import pyarrow.parquet as pq  # type: ignore[import-untyped]
    except ImportError as error:
        raise MissingExtraError("lerobot", "reading and writing LeRobot datasets", error) from None
    return pa, pq, pc


def to_column(values: np.ndarray) -> Any:
    """(N, *shape) → a pyarrow array of N rows: plain for shape (), else nested fixed lists."""
    pa, _, _ = pyarrow_modules()
    values = np.ascontiguousarray(values)
    column = pa.array(values.reshape(-1))
    for size in reversed(values.shape[1:]):
        column = pa.FixedSizeListArray.from_arrays(column, size)
    return column


def from_column(column: Any, rows: int, shape: tuple[int, ...], dtype: np.dtype[Any], where: str):
    """A pyarrow (chunked) array of ``rows`` rows as an (rows, *shape) numpy array of ``dtype``.

    ``shape`` is the element shape (() for a scalar). A null, a ragged row or a value count
    that does not match the shape raises ``LeRobotFormatError`` naming ``where``."""
    pa, _, _ = pyarrow_modules()
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    if isinstance(column, pa.ExtensionArray):  # datasets' Array2D/3D…: lists underneath
        column = column.storage
    if column.null_count:
        raise LeRobotFormatError(f"{where}: {column.null_count} null value(s)")
    while (
        pa.types.is_list(column.type)
        or pa.types.is_large_list(column.type)
        or (pa.types.is_fixed_size_list(column.type))
    ):
        column = column.flatten()
        if isinstance(column, pa.ExtensionArray):
            column = column.storage
        if column.null_count:
            raise LeRobotFormatError(f"{where}: null value(s) inside its lists")
    expected = rows * int(np.prod(shape, dtype=np.int64))
    if len(column) != expected:
        raise LeRobotFormatError(
            f"{where}: {len(column)} values for {rows} rows of shape {shape} (expected {expected})"
        )
    try:
        flat = column.to_numpy(zero_copy_only=False)
        return np.asarray(flat).astype(dtype, copy=False).reshape(rows, *shape)
    except (TypeError, ValueError) as err:
        raise LeRobotFormatError(f"{where}: cannot read as {dtype} ({err})") from None


def write_table(path: Path, columns: Mapping[str, Any], metadata: Mapping[str, str] | None = None):
    """Write a parquet file of the given pyarrow columns (all of one length)."""
    pa, pq, _ = pyarrow_modules()
    table = pa.table(dict(columns))
    if metadata:
        table = table.replace_schema_metadata({k: v.encode() for k, v in metadata.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_table(path: Path, where: str) -> Any:
    """The parquet file at ``path`` as a pyarrow table, or ``LeRobotFormatError``."""
    pa, pq, _ = pyarrow_modules()
    if not path.is_file():
        raise LeRobotFormatError(f"{path}: missing ({where})")
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise LeRobotFormatError(f"{path}: not a readable parquet file ({err})") from None


def tasks_table_columns(tasks: Sequence[str]) -> tuple[dict[str, Any], dict[str, str]]:
    """The columns and schema metadata of ``meta/tasks.parquet``.

    LeRobot reads it with pandas and looks tasks up in the frame's index, so the task text is
    stored as a named pandas index ("task") next to the ``task_index`` column; the pandas
    metadata (the documented ``b"pandas"`` schema key) says which column is the index."""
    pa, _, _ = pyarrow_modules()
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    columns = {
        "task_index": pa.array(range(len(tasks)), pa.int64()),
        "task": pa.array(list(tasks), pa.string()),
    }
    return columns, {"pandas": json.dumps(pandas_meta)}


def task_texts(table: Any, where: str) -> dict[int, str]:
    """task_index → task text from a tasks table, wherever pandas put the text."""
    names = table.column_names
    metadata = table.schema.metadata or {}
    candidates = ["task"]
    if b"pandas" in metadata:
        try:
            index_columns = json.loads(metadata[b"pandas"]).get("index_columns", [])
        except (ValueError, AttributeError):
            index_columns = []
        candidates = [c for c in index_columns if isinstance(c, str)] + candidates
    candidates.append("__index_level_0__")
    text_column = next((c for c in candidates if c in names), None)
    if text_column is None or "task_index" not in names:
        raise LeRobotFormatError(
            f"{where}: needs a task_index column and the task text (a 'task' column or the "
            f"pandas index); it has {names}"
        )
    indices = from_column(table.column("task_index"), table.num_rows, (), np.dtype("int64"), where)
    texts = [str(t) for t in table.column(text_column).to_pylist()]
    return {int(i): t for i, t in zip(indices, texts, strict=True)}
