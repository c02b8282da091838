"""The task suite: what a task is (``base``), shared object helpers (``objects``), the decorator
that registers a task (``registration``), lookup by name (``registry``) and the built-in tasks,
one file each (``suite``)."""
