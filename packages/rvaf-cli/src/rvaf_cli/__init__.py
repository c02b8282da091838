"""The ``rvaf`` command line, thin over the RVAF libraries."""

__version__ = "0.1.0"
