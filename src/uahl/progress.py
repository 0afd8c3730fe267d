"""Progress that reads well in a terminal and in a log file.

On a terminal, :func:`progress_bar` is a tqdm bar. When its stream is not a terminal
(``uahl demo > demo.log 2>&1``), carriage-return updates would fill the log with
thousands of bar states; there it prints one plain line every :data:`LINE_EVERY_S`
seconds and one when the bar closes (per epoch for the trainer's bars).

:class:`Heartbeat` prints a line every few seconds while a long step that has no counter
of its own runs (``uahl evaluate``), naming the step that was last announced.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

#: Seconds between two progress lines when the output is not a terminal.
LINE_EVERY_S = 10.0


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


class LineProgress:
    """The part of tqdm's interface the package uses, writing whole lines."""

    def __init__(self, total=None, *, desc: str = "", initial: float = 0, unit: str = "it",
                 disable: bool = False, file=None, every_s: float = LINE_EVERY_S,
                 **_ignored) -> None:  # fmt: skip
        self.total, self.n, self.desc, self.unit = total, initial, desc, unit
        self.disable, self.file, self.every_s = disable, file, every_s
        self._start = self._last = time.monotonic()
        self._postfix = ""
        self._closed = False

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: float = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            self._print()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._print()

    def _print(self) -> None:
        if self.disable:
            return
        elapsed = time.monotonic() - self._start
        if self.total:
            share = self.n / self.total
            left = elapsed * (1 - share) / share if share > 0 else float("nan")
            rest = f" ~{_clock(left)} left" if share < 1 and left == left else ""
            count = f"{self.n:.0f}/{self.total:.0f} {self.unit} ({100 * share:.0f} %)"
        else:
            count, rest = f"{self.n:.0f} {self.unit}", ""
        post = f", {self._postfix}" if self._postfix else ""
        stream = self.file or sys.stderr
        print(f"{self.desc}: {count}, {_clock(elapsed)} elapsed{rest}{post}", file=stream,
              flush=True)  # fmt: skip


def progress_bar(total=None, *, file=None, **kwargs):
    """A tqdm bar on a terminal, else a :class:`LineProgress` (same arguments)."""
    stream = file or sys.stderr
    if _is_terminal(stream):
        from tqdm.auto import tqdm

        return tqdm(total=total, file=file, **kwargs)
    return LineProgress(total, file=file, **kwargs)


class Heartbeat:
    """While the ``with`` block runs: every ``every_s`` seconds, ``echo`` one line with
    the time elapsed and the step last announced through :meth:`echo`."""

    def __init__(self, echo: Callable[[str], None], label: str, every_s: float = 15.0) -> None:
        self._echo, self.label, self.every_s = echo, label, every_s
        self._step = "starting"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)
        self._start = time.monotonic()

    def echo(self, line: str) -> None:
        """Pass a line on and remember it as the current step."""
        self._step = line.strip()
        self._echo(line)

    def _beat(self) -> None:
        while not self._stop.wait(self.every_s):
            elapsed = _clock(time.monotonic() - self._start)
            self._echo(f"{self.label}: {elapsed} elapsed, working on: {self._step}")

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
