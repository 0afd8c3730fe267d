"""Columns of the fusion input matrix H (paper: h = [β_ml, δ_ml, β_vm1, δ_vm1, β_vm2, δ_vm2]).

All columns are SI: β in rad, δ_ml and δ_vm2 in rad², δ_vm1 in rad/s. Expert fusion
also needs the speedometer v_s (m/s) for Eq. 11, so its matrix has one more column; the
gated DF reads context columns too (:data:`CONTEXT_COLUMNS`), two of them derived.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from uahl.errors import DataError

H_COLUMNS = ("beta_ml", "delta_ml", "beta_vm1", "delta_vm1", "beta_vm2", "delta_vm2")
EF_COLUMNS = H_COLUMNS + ("speed",)
ESTIMATE_COLUMNS = ("beta_ml", "beta_vm1", "beta_vm2")
"""The component estimates (rad): what the gated DF combines and what passes unclipped.
Not every ``beta_`` column is one: ``beta_gap`` is context."""
CONTEXT_COLUMNS = ("speed", "abs_lat_acc", "beta_gap")
"""Context for the fusion variants: v_s (m/s), |a_y| (m/s²), |β_ml − β_vm2| (rad)."""
GATED_COLUMNS = H_COLUMNS + CONTEXT_COLUMNS
DERIVED = {
    "abs_lat_acc": lambda c: np.abs(c["lat_acc"]),
    "beta_gap": lambda c: np.abs(c["beta_ml"] - c["beta_vm2"]),
}
"""Columns computed from others (arrays or one tick's floats alike)."""


def column_value(components: Mapping, name: str):
    """One named column: stored, or derived (:data:`DERIVED`) from stored ones."""
    if name in components or name not in DERIVED:
        return components[name]
    return DERIVED[name](components)


def fusion_matrix(
    components: Mapping[str, np.ndarray], columns: Sequence[str] = H_COLUMNS
) -> np.ndarray:
    """Stack the named 1-D component arrays into an (N, k) float64 matrix, in ``columns`` order."""
    needs = {"abs_lat_acc": ("lat_acc",), "beta_gap": ("beta_ml", "beta_vm2")}
    missing = [c for c in columns if c not in components
               and not (c in DERIVED and all(n in components for n in needs[c]))]  # fmt: skip
    if missing:
        raise DataError(f"fusion input lacks {missing}; has {sorted(components)}")
    cols = [np.asarray(column_value(components, c), dtype=np.float64).reshape(-1)
            for c in columns]  # fmt: skip
    lengths = {c: a.size for c, a in zip(columns, cols, strict=True)}
    if len(set(lengths.values())) > 1:
        raise DataError(f"fusion input columns differ in length: {lengths}")
    if not cols:
        raise DataError("fusion_matrix needs at least one column")
    return np.column_stack(cols)


def column_indices(columns: Sequence[str], subset: Sequence[str]) -> list[int]:
    """Positions of ``subset`` in ``columns`` (a DataError names what is missing)."""
    missing = [c for c in subset if c not in columns]
    if missing:
        raise DataError(f"columns {missing} not in {list(columns)}")
    return [list(columns).index(c) for c in subset]
