"""The sensor folder's file digests: a damaged or altered file is refused in one line.

A weight file with flipped bytes would end in a library's traceback, and one whose values
were scaled would load and print an absurd β. :func:`file_digests` records the SHA-256 of
every file the sensor reads (saved under the manifest's ``files``); :func:`verify_folder`
checks them all before any is read, naming the first file that differs. A sensor saved
before the digests existed loads with a one-line note (:class:`uahl.errors.DataWarning`):
its files cannot be checked, but they were valid for the version that wrote them.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

from uahl.atomic import sha256_file
from uahl.errors import DataError, DataWarning

#: Files of a sensor folder that change after it was saved and are not its model: the
#: manifest itself, the online-adaptation state (rewritten by ``--save-adaptation``), the
#: split written beside it and an ONNX export (with its own digests in ``onnx.json``).
UNHASHED_PARTS = ("manifest.json", "adaptation", "split.json", "onnx")


def file_digests(folder: Path) -> dict[str, str]:
    """``{relative path: SHA-256}`` of the files under ``folder`` the sensor reads."""
    out = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder)
        if rel.parts[0] in UNHASHED_PARTS or rel.name.startswith("."):
            continue
        out[rel.as_posix()] = sha256_file(path)
    return out


def verify_file(path: Path, expected: str | None) -> None:
    """Refuse ``path`` when it is missing or its SHA-256 is not ``expected`` (None: skip)."""
    if expected is None:
        return
    if not path.is_file():
        raise DataError("listed in the sensor's manifest but missing; restore the sensor "
                        "folder or fit it again", file=str(path))  # fmt: skip
    if sha256_file(path) != expected:
        raise DataError("damaged or altered: its SHA-256 differs from the one the sensor's "
                        "manifest recorded when it was saved; restore the sensor folder or "
                        "fit it again", file=str(path))  # fmt: skip


def verify_folder(folder: Path, manifest: Mapping) -> None:
    """Check every digest of ``manifest["files"]`` (a note when the sensor has none)."""
    digests = manifest.get("files")
    if digests is None:
        warnings.warn(f"{folder}: the sensor was saved without file digests (an older uahl): "
                      f"its files cannot be checked for damage; save it again to add them",
                      DataWarning, stacklevel=3)  # fmt: skip
        return
    if not isinstance(digests, Mapping):
        raise DataError("the manifest's 'files' must map file names to SHA-256 digests",
                        file=str(folder / "manifest.json"))  # fmt: skip
    for rel, expected in digests.items():
        verify_file(folder / rel, str(expected))


def unreadable(path: Path, exc: BaseException) -> DataError:
    """A one-line error for a file a library could not parse (a sensor without digests)."""
    first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
    return DataError(
        f"cannot read the sensor file ({type(exc).__name__}: {first}); the "
        f"sensor folder is damaged: restore it or fit it again",
        file=str(path),
    )
