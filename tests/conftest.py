"""Fixtures shared by the test files; ``tests.helpers`` holds code shared with bench/."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # ``import tests.helpers…`` also under a bare ``pytest``
    sys.path.insert(0, str(ROOT))


@pytest.fixture
def one_thread():
    """Tiny models: one torch thread avoids OpenMP contention on a shared 2-core machine."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
