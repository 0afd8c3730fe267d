"""Table 3: deep fusion on pairs of components (paper's ablation study).

Each subset keeps the β and δ columns of two components, e.g. "ML+VMM-1" uses
(β_ml, δ_ml, β_vm1, δ_vm1). DF is fitted on the fit rows and scored with
:func:`uahl.metrics.point_metrics` on the test rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uahl.fusion.columns import H_COLUMNS, column_indices
from uahl.fusion.deep import DeepFusion
from uahl.metrics import point_metrics

_PARTS = {
    "ML": ("beta_ml", "delta_ml"),
    "VMM-1": ("beta_vm1", "delta_vm1"),
    "VMM-2": ("beta_vm2", "delta_vm2"),
}
TABLE3_SUBSETS = {
    "ML+VMM-1": _PARTS["ML"] + _PARTS["VMM-1"],
    "ML+VMM-2": _PARTS["ML"] + _PARTS["VMM-2"],
    "VMM-1+VMM-2": _PARTS["VMM-1"] + _PARTS["VMM-2"],
}


def table3_ablation(
    H_fit: np.ndarray,
    y_fit: np.ndarray,
    H_test: np.ndarray,
    y_test: np.ndarray,
    *,
    columns: Sequence[str] = H_COLUMNS,
    subsets: dict[str, Sequence[str]] | None = None,
    include_all: bool = True,
    **df_params,
) -> dict[str, dict]:
    """Per subset: its columns, MAE / MSE / MaxE (deg, deg²) and the number of test rows.

    ``columns`` names the columns of H; ``include_all`` adds the full-H DF ("ALL") as the
    reference row; ``df_params`` go to :class:`DeepFusion` (e.g. ``random_state``).
    """
    subsets = dict(TABLE3_SUBSETS if subsets is None else subsets)
    if include_all:
        subsets["ALL"] = tuple(H_COLUMNS)
    H_fit, H_test = np.asarray(H_fit, float), np.asarray(H_test, float)
    out = {}
    for name, cols in subsets.items():
        idx = column_indices(columns, cols)
        est = DeepFusion(**df_params).fit(H_fit[:, idx], y_fit)
        m = point_metrics(est.predict(H_test[:, idx]), np.asarray(y_test, float))
        out[name] = {
            "columns": list(cols),
            "mae_deg": m.mae_deg,
            "mse_deg2": m.mse_deg2,
            "maxe_deg": m.maxe_deg,
            "n": m.n,
        }
    return out
