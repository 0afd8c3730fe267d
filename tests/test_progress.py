"""Progress in a log file: plain lines instead of carriage-return bar updates."""

from __future__ import annotations

import io
import time

from uahl.progress import Heartbeat, LineProgress, progress_bar


def test_a_bar_into_a_file_prints_lines_not_carriage_returns():
    out = io.StringIO()
    bar = progress_bar(total=400, desc="model epoch 1/3", file=out, leave=False)
    assert isinstance(bar, LineProgress)  # a StringIO is not a terminal
    for _ in range(400):
        bar.update(1)
        bar.set_postfix(loss="0.1234")
    bar.close()
    bar.close()  # once only
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines == ["model epoch 1/3: 400/400 it (100 %), 0:00 elapsed, loss=0.1234"]


def test_a_line_every_interval_and_a_disabled_bar_is_silent():
    out = io.StringIO()
    with LineProgress(total=4, desc="simulate", unit="%", file=out, every_s=0.0) as bar:
        for _ in range(4):
            bar.update(1)
    lines = out.getvalue().splitlines()
    assert len(lines) == 5 and lines[0].startswith("simulate: 1/4 % (25 %), 0:00 elapsed ~")
    assert lines[-1].startswith("simulate: 4/4 % (100 %)")
    quiet = io.StringIO()
    with LineProgress(total=4, desc="x", file=quiet, every_s=0.0, disable=True) as bar:
        bar.update(4)
    assert quiet.getvalue() == ""


def test_a_heartbeat_names_the_step_last_announced():
    lines: list[str] = []
    with Heartbeat(lines.append, "evaluate", every_s=0.01) as beat:
        beat.echo("  12 scenario(s), 3400 windows at t = L (stride 5)")
        deadline = time.monotonic() + 10
        while len(lines) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert lines[0] == "  12 scenario(s), 3400 windows at t = L (stride 5)"
    assert lines[1] == ("evaluate: 0:00 elapsed, working on: 12 scenario(s), 3400 windows "
                        "at t = L (stride 5)")  # fmt: skip
