"""``--out`` (and output arguments) handled the same way by every command.

:class:`OutPath` is a click parameter type. It checks the place before the command does
any work and returns a :class:`pathlib.Path`. The rules, per ``kind``:

``"file"`` (one output file)
    an existing file is replaced (atomically); an existing folder, or a path ending in
    ``/``, is an error that asks for a file name; missing parent folders are created.
``"dir"`` (an output folder)
    an existing folder is used (files of the same names in it are replaced); a new path
    (with or without a trailing ``/``) is created by the command; an existing file is an
    error.
``"file_or_dir"`` (one file for one input, a folder for several)
    a path with a file suffix (``suffixes``: ``.csv``, ``.parquet``) that is not an
    existing folder is a file, by the rules of ``"file"``; anything else (an existing
    folder, a path ending in ``/``, a new path without such a suffix) is a folder, created
    now; :func:`output_file` then names the file inside it.

In every kind, a place that cannot be written (no write permission on the nearest
existing folder, or a file in the way of a folder) is an error naming it. Errors are
:class:`click.BadParameter` (exit 2, one line, the option named).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import click

from uahl.errors import UahlError

Kind = Literal["file", "dir", "file_or_dir"]


def _nearest_existing(path: Path) -> Path:
    for parent in (path, *path.parents):
        if parent.exists():
            return parent
    return Path(".")


def _check_writable(folder: Path, what: str) -> None:
    """``folder`` (which will hold the output) or its nearest existing ancestor must be a
    folder we may write in; ``what`` starts the message ("cannot write X")."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise click.BadParameter(f"{what}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise click.BadParameter(f"{what}: no permission to write in {base}")


class OutPath(click.ParamType):
    """An output path checked by the rules of the module docstring."""

    name = "path"

    def __init__(self, kind: Kind = "file", suffixes: tuple[str, ...] = (".csv", ".parquet")):
        self.kind = kind
        self.suffixes = suffixes

    def convert(self, value, param, ctx) -> Path:  # noqa: ANN001
        if isinstance(value, Path):
            value = str(value)
        text = os.fspath(value)
        path = Path(text)
        folder_syntax = text.endswith(("/", os.sep))
        if self.kind == "file":
            if folder_syntax or path.is_dir():
                self.fail(f"{text} is a folder; give a file name, e.g. {path / 'out.csv'}",
                          param, ctx)  # fmt: skip
        elif self.kind == "dir":
            if path.exists() and not path.is_dir():
                self.fail(f"{text} is an existing file; give a folder", param, ctx)
        elif folder_syntax or path.is_dir() or path.suffix.lower() not in self.suffixes:
            try:
                _check_writable(path, f"cannot create the output folder {text}")
                path.mkdir(parents=True, exist_ok=True)
            except click.BadParameter as exc:
                self.fail(exc.message, param, ctx)
            except OSError as exc:
                self.fail(f"cannot create the folder {text}: {exc.strerror}", param, ctx)
            return path
        try:
            if self.kind == "dir":
                _check_writable(path, f"cannot create the output folder {text}")
            else:
                _check_writable(path.parent, f"cannot write {text}")
        except click.BadParameter as exc:
            self.fail(exc.message, param, ctx)
        return path


def output_file(target: Path, name: str, *, many: bool) -> Path:
    """The file to write for one of possibly ``many`` outputs under a ``file_or_dir``
    target: ``target / name`` in a folder, else ``target`` itself (one output only)."""
    if target.is_dir():
        return target / name
    if many:
        raise UahlError(f"{target} is a file but there are several outputs; give a folder")
    return target


#: Split methods of ``--split`` (uahl.data.continuous.SPLIT_METHODS; listed here so that
#: `--help` imports nothing).
SPLIT_METHODS = ("time-continuous", "scenario")


class SplitParam(click.ParamType):
    """``--split``: a method name (``time-continuous``, ``scenario``) or an existing split.json."""

    name = "time-continuous|scenario|FILE"

    def convert(self, value, param, ctx):  # noqa: ANN001
        text = os.fspath(value)
        if text in SPLIT_METHODS:
            return text
        if not Path(text).is_file():
            self.fail(f"{text!r} is neither a split method ({', '.join(SPLIT_METHODS)}) nor "
                      "an existing split.json", param, ctx)  # fmt: skip
        return text


#: ``--split`` of every command that trains: a method or a split.json instead of the default.
SPLIT_OPTION = click.option(
    "--split",
    "split_file",
    type=SplitParam(),
    default=None,
    help="time-continuous (recordings in index order cut 70/10/20, ReV-StED's protocol), "
    "scenario (seeded, stratified by maneuver) or a split.json FILE. Default: "
    "time-continuous for the seven ReVSTED_recording_N files, else scenario.",
)


def model_list(text: str, option: str) -> tuple[str, ...]:
    """A comma list of registered model names (``none``: empty), refused in one line when
    one is unknown."""
    from uahl.errors import ConfigError
    from uahl.ml.registry import MODEL_NAMES

    if text.strip() == "none":
        return ()
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = sorted(set(names) - set(MODEL_NAMES))
    if unknown:
        raise ConfigError(f"{option}: unknown model(s) {unknown}; known: {', '.join(MODEL_NAMES)}")
    return names
