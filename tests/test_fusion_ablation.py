"""Table 3 ablation: DF on pairs of components."""

import numpy as np
import pytest

from uahl.fusion import H_COLUMNS, DeepFusion, table3_ablation
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.metrics import point_metrics


def test_table3_subsets():
    (X, y, _), (Xt, yt, _) = synthetic_fusion_data(4000, 0), synthetic_fusion_data(4000, 2)
    H, Ht = X[:, :6], Xt[:, :6]
    table = table3_ablation(H, y, Ht, yt, epochs=30)
    assert list(table) == ["ML+VMM-1", "ML+VMM-2", "VMM-1+VMM-2", "ALL"]
    assert table["ML+VMM-2"]["columns"] == ["beta_ml", "delta_ml", "beta_vm2", "delta_vm2"]
    ref = DeepFusion(epochs=30).fit(H[:, [0, 1, 4, 5]], y).predict(Ht[:, [0, 1, 4, 5]])
    assert table["ML+VMM-2"]["mae_deg"] == point_metrics(ref, yt).mae_deg
    # known answer: VMM-2 is the better partner of ML (smaller noise than VMM-1), and
    # without ML the pair of VMMs is the worst
    mae = {k: v["mae_deg"] for k, v in table.items()}
    assert mae["ML+VMM-2"] < mae["ML+VMM-1"] < mae["VMM-1+VMM-2"]
    assert mae["ALL"] < mae["ML+VMM-1"]
    assert all(r["n"] == yt.size for r in table.values())
    # columns given in another order are picked by name
    order = list(reversed(H_COLUMNS))
    again = table3_ablation(H[:, ::-1], y, Ht[:, ::-1], yt, columns=order, epochs=30)
    assert again["ML+VMM-2"]["mae_deg"] == pytest.approx(table["ML+VMM-2"]["mae_deg"])
    assert np.isfinite([r["maxe_deg"] for r in table.values()]).all()
