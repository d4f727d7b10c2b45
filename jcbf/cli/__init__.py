"""The command-line layer: argument parsers and the flag -> config mapping.

Only this package knows flags and exit codes. Each ``python -m jcbf.X`` is a thin
``jcbf/X/__main__.py`` shim that calls ``jcbf.cli.X.main``; the library packages below
never import from here (the import-linter contract in ``pyproject.toml`` checks it).

Why argparse rather than a config-to-flags library such as tyro: tyro derives one flag
per (nested) dataclass field and reports errors as a multi-line panel with a usage
block, while this project's flags are fewer and flatter than its configs (``--solver``
sets ``ControllerConfig.solver.name``, ``--zeta`` sets two fields, ``--scenario`` and
``--scenario-file`` are exclusive) and every error is one line naming the flag
(``tests/test_cli_errors.py``). Keeping argparse keeps both; the configs themselves
validate their fields, and :func:`cli_main` renames a field to its flag.
"""
