"""The Meta-World suite (issue 20): its task table (``suite``, importable anywhere) and the
adapter that runs its tasks (``environment``, which needs Meta-World's own environment,
``suites/metaworld``)."""
