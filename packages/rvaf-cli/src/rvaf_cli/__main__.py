"""``python -m rvaf_cli`` runs the ``rvaf`` command."""

from rvaf_cli.app import main

main()
