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


class DataWarning(UserWarning):
    """Input that loads but looks unusual (an odd ratio between channels, reversing).

    Shown as one line ``DataWarning: message``, never with the source line that raised it
    (the user's file is the point, not the package's code).
    """


def _format_warning(message, category, filename, lineno, line=None):  # noqa: ANN001
    if isinstance(category, type) and issubclass(category, DataWarning):
        return f"{category.__name__}: {message}\n"
    return _default_format(message, category, filename, lineno, line)


import warnings as _warnings  # noqa: E402  (kept beside its only use)

_default_format = _warnings.formatwarning
_warnings.formatwarning = _format_warning
