"""The task base class, the objects tasks build from, the registry, and the suite of tasks.

A regular package (not a namespace package) so that the layering checks, which walk packages by
their ``__init__.py``, see the modules under it.
"""
