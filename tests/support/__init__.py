"""Helpers shared by the tests (not tests themselves): paths, independent solvers, golden runners, Storm glue.

Importable as ``support`` because pytest puts ``tests/`` on ``sys.path`` (``pythonpath`` in
pyproject.toml); the two ``update_*goldens.py`` scripts do the same for themselves.
"""
