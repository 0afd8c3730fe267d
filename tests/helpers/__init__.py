"""Helpers shared by the tests and bench/ (import as ``helpers.NAME`` with tests/ on the path)."""
