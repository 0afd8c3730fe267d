"""Estimator parameters as JSON state and back (every fusion's ``get_state`` /
``from_state``); no imports of the estimators, so that each of them can use it."""

from __future__ import annotations

import numpy as np


def params_to_state(params: dict) -> dict:
    """An estimator's ``get_params()`` as JSON: its tuples (columns, hidden, candidates,
    components) as lists of plain Python values."""
    def plain(x):
        return x.item() if isinstance(x, np.generic) else x

    return {k: [plain(x) for x in v] if isinstance(v, tuple) else plain(v)
            for k, v in params.items()}  # fmt: skip


def params_from_state(params: dict) -> dict:
    """:func:`params_to_state` undone: the JSON lists back to the tuples estimators take."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
