"""Atomic file output (write to a temporary file beside the target, then rename) and JSON.

A crash, an interrupt or a full disk never leaves a half-written result under the final
name: :func:`atomic_path` for one file, :func:`atomic_dir` for a folder of files (an ONNX
export, a sensor) whose index file is moved in last. :func:`sha256_file` is the digest the
sensor's manifest keeps of every file it reads.
:func:`jsonable` is the one conversion of results (numpy scalars and arrays, paths,
non-finite floats) into what strict JSON can hold.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)  # the only way to read it is to set it
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path; on success it is renamed to ``path``, on error removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    # mkstemp creates 0600; give the result the permissions open() would (0666 & ~umask).
    os.chmod(tmp, 0o666 & ~_umask())
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold Ctrl-C back while a short commit step runs; raise it when the step is done
    (so a folder's files are never half moved in)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _files_under(folder: Path) -> list[Path]:
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


def _commit_dir(tmp: Path, path: Path, index: str | None) -> None:
    """Move the files of ``tmp`` into ``path``; ``index`` (removed from ``path`` first) last."""
    if not path.exists():
        os.replace(tmp, path)
        return
    if index is not None:
        (path / index).unlink(missing_ok=True)
    files = _files_under(tmp)
    files.sort(key=lambda rel: rel.as_posix() == index)  # the index file last
    for rel in files:
        (path / rel).parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / rel, path / rel)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, *, index: str | None = None) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``path``; on success its files replace those of
    the same names in ``path`` (created if missing; other files there are kept), ``index``
    moved last; on any error or interrupt it is removed and ``path`` stays as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700
    try:
        yield tmp
        with deferred_interrupts():
            _commit_dir(tmp, path, index)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def sha256_file(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, as 64 hex digits."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def read_json(path: str | os.PathLike, *, what: str) -> Any:
    """Parse a JSON file; an unreadable or invalid file is a DataError naming it."""
    from uahl.errors import DataError

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read {what}: {exc}", file=str(path)) from exc


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python numbers and lists, paths as strings,
    tuples as lists, keys as strings, and NaN/±inf as None (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy scalars and arrays (and 0-d tensors)
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj
