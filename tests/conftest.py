"""Fixtures shared by the test files; ``tests/helpers`` holds every helper module of the
tests (reference implementations, simulators, stand-in and tiny sensors), shared with
bench/, imported as ``helpers.NAME``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:  # ``import helpers.…`` under any pytest import mode
    sys.path.insert(0, str(TESTS))


@pytest.fixture
def one_thread():
    """Tiny models: one torch thread avoids OpenMP contention on a shared 2-core machine."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
