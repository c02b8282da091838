"""``rvaf view``: a dataset or an evaluation's results in rerun (the extra ``rvaf-cli[view]``).

One concept a module: ``sources`` (what a path holds), ``point_cloud`` (RGB-D back-projected
into the base frame, numpy only), ``dataset_logging`` and ``evaluation_logging`` (what is
logged, under which entity paths), ``evaluation_records`` (``results.json`` read back into
typed records), ``sinks`` (where the recording goes: an ``.rrd`` file, a spawned viewer, a
web viewer) and ``view`` (the one function the command calls). The entity paths, frames and
units are in docs/ARCHITECTURE.md, "Viewing data (``rvaf view``)".

This package's ``__init__`` imports nothing heavy, so that ``rvaf --help`` works without
rerun; the command calls :func:`require_rerun` before it imports the modules that use it.
"""

from __future__ import annotations

VIEW_EXTRA = "pip install 'rvaf-cli[view]'"


class RerunMissingError(ImportError):
    """rerun-sdk is not installed: the message says how to install the extra."""


def require_rerun() -> None:
    """Return if ``rerun`` imports, else raise :class:`RerunMissingError`."""
    try:
        import rerun  # noqa: F401
    except ImportError as error:
        raise RerunMissingError(
            f"rvaf view needs rerun-sdk, which is not installed: {VIEW_EXTRA} (cause: {error})"
        ) from None
