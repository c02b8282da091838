"""One module per ``rvaf`` command group."""
