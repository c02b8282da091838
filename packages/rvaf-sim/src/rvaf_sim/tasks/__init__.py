"""The task suite: what a task is (``base``), shared object helpers (``objects``), the decorator
that registers a task (``registration``), lookup by name (``registry``) and the built-in tasks,
one file each (``suite``).

A regular package (not a namespace package), so that the layering checks, which walk packages
by their ``__init__.py``, see every module under it."""
