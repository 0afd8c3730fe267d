"""Lazy imports of the optional ``uahl[vehicle-logs]`` libraries, with an error naming the extra."""

from __future__ import annotations

import importlib
from types import ModuleType

from uahl.errors import UahlError

EXTRA = "vehicle-logs"


class MissingExtraError(UahlError, ImportError):
    """An optional library needed for vehicle logs is not installed."""


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{what} needs the Python package {module.split('.')[0]!r}: "
            f"pip install 'uahl[{EXTRA}]'"
        ) from exc
