"""Errors a user can act on. The CLI prints them without a traceback."""

from __future__ import annotations


class UahlError(Exception):
    """Base class of every error that is the input's fault, not a bug."""


class DataError(UahlError, ValueError):
    """Bad input data, located by file, column and row where known."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        column: str | None = None,
        row: int | None = None,
    ) -> None:
        self.file, self.column, self.row = file, column, row
        where = ", ".join(
            part
            for part in (
                f"file {file}" if file is not None else "",
                f"column {column!r}" if column is not None else "",
                f"row {row}" if row is not None else "",
            )
            if part
        )
        super().__init__(f"{where}: {message}" if where else message)


class ConfigError(UahlError, ValueError):
    """A configuration value (an option, a JSON config, a preset name) that is not allowed."""
