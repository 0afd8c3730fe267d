"""uahl: uncertainty-aware hybrid virtual sensors (vehicle sideslip angle)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("uahl")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"
