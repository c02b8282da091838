# The same checks as .ci/run's, before each commit; install once with `uvx pre-commit install`
# (pre-commit itself is not a workspace dependency).
# Every hook is local and runs the workspace's own tools, so nothing is fetched for them.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: uv run --frozen ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: uv run --frozen ruff format --force-exclude --check
        language: system
        types: [python]
      - id: lint-imports
        name: lint-imports (the layering contract)
        entry: uv run --frozen lint-imports
        language: system
        pass_filenames: false
        files: ^(packages/.*\.py|pyproject\.toml)$
      - id: mypy
        name: mypy
        entry: uv run --frozen mypy
        language: system
        pass_filenames: false
        files: ^(packages/.*\.py|pyproject\.toml)$
