"""The ``rvaf`` command line: ``app`` (the Typer application), ``commands`` (the thin Typer
layer, one module per command group) and ``workflows`` (the jobs that compose several libraries:
quickstart, ablation, bridge collection, deploy session). See the package README."""

import importlib.metadata

__version__ = importlib.metadata.version("rvaf-cli")
