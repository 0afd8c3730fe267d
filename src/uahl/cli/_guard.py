"""What every command shares around its work: nothing lost, nothing half-written, one line.

* :func:`guard_command` wraps a command's callback so that an output path (a parameter of
  type :class:`uahl.cli._options.OutPath`) that resolves to one of its inputs (a
  :class:`click.Path` parameter), symbolic and hard links included, is refused before
  the command writes or computes anything: ``uahl run S X.csv --out X.csv`` would replace
  the recording it reads with its own output.
* :func:`run_guarded` turns an interrupt (Ctrl-C, SIGTERM) into one line and exit status
  130 (143 for SIGTERM), a closed output pipe into a quiet exit, and an operating-system
  error (an unwritable or vanished path) into one line naming the path. Outputs are
  written atomically (:mod:`uahl.atomic`), so an interrupt leaves the whole output or none.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import click

from uahl.cli._options import OutPath
from uahl.errors import UahlError

#: Exit status of a command stopped by Ctrl-C (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
EXIT_BROKEN_PIPE = 141


def _values(value) -> list[Path]:
    """A parameter's path value(s) as a list (``multiple=True`` / ``nargs`` give tuples)."""
    if value is None:
        return []
    if isinstance(value, list | tuple):
        return [Path(os.fspath(v)) for v in value if v is not None]
    if isinstance(value, str | os.PathLike):
        return [Path(os.fspath(value))]
    return []


def same_place(a: Path, b: Path) -> bool:
    """Whether two paths name the same file or folder (links and hard links included)."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _parameter_name(param: click.Parameter) -> str:
    if isinstance(param, click.Option):
        return param.opts[0]
    return (param.name or "").upper()


def check_outputs(command: click.Command, params: dict) -> None:
    """Refuse an output of ``command`` that is one of its inputs (a :class:`UahlError`)."""
    outputs, inputs = [], []
    for param in command.params:
        if isinstance(param.type, OutPath):
            outputs += [(param, p) for p in _values(params.get(param.name))]
        elif isinstance(param.type, click.Path):
            inputs += [(param, p) for p in _values(params.get(param.name))]
    for out_param, out in outputs:
        for in_param, inp in inputs:
            if same_place(out, inp):
                raise UahlError(
                    f"{_parameter_name(out_param)} {out} is the input {_parameter_name(in_param)}"
                    f" {inp}: writing it would destroy what is read; give another output path"
                )


def guard_command(command: click.Command) -> click.Command:
    """Wrap ``command``'s callback (and, for a group, its subcommands') with
    :func:`check_outputs`; returns the command."""
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            guard_command(sub)
    callback = command.callback
    if callback is None or getattr(callback, "_uahl_guarded", False):
        return command

    @functools.wraps(callback)
    def guarded(*args, **kwargs):
        check_outputs(command, click.get_current_context().params)
        return callback(*args, **kwargs)

    guarded._uahl_guarded = True  # type: ignore[attr-defined]
    command.callback = guarded
    return command


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be, so that the same cleanup runs."""


def _raise_terminated(signum, frame):  # noqa: ANN001
    raise _Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM unwinds like Ctrl-C (temporary files removed) while a command runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _quiet_stdout() -> None:
    """After a closed pipe: point stdout at /dev/null so the exit's flush cannot fail."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _os_error_line(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else ""
    what = exc.strerror or str(exc)
    return f"{where}: {what}" if where else what


def run_guarded(work: Callable[[], object]) -> object:
    """Run ``work`` (a command's invocation) with the one-line endings of the module
    docstring; a :class:`UahlError` prints as ``error: ...`` with exit status 2."""
    try:
        with _sigterm_as_interrupt():
            return work()
    except UahlError as exc:
        click.secho(f"error: {exc}", fg="red", err=True)
        sys.exit(2)
    except BrokenPipeError:
        _quiet_stdout()
        sys.exit(EXIT_BROKEN_PIPE)
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, _Terminated)
        what = "terminated (SIGTERM)" if terminated else "interrupted (Ctrl-C)"
        click.secho(f"{what}: stopped before the end; every file is written whole or not "
                    f"at all", fg="red", err=True)  # fmt: skip
        sys.exit(EXIT_TERMINATED if terminated else EXIT_INTERRUPTED)
    except OSError as exc:
        click.secho(f"error: {_os_error_line(exc)}", fg="red", err=True)
        sys.exit(2)
