"""The small synthetic training and validation windows shared by the ML training tests."""

from __future__ import annotations

from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset


def tiny_windows(seed: int = 0):
    """(train, validation, normalizer): one 1500-sample recording in five scenarios; the
    first four train at stride 4, the last validates at stride 8."""
    rec = synthetic_recording(1500, scenario_length=300, noise=0.01, seed=seed)
    ids = [s.scenario_id for s in rec.scenarios]
    norm = Normalizer.fit([rec], ids[:4])
    kw = {"encoder_length": 20, "context_length": 5, "forecast_length": 5, "normalizer": norm}
    train_ds = WindowDataset([rec], scenario_ids=ids[:4], stride=4, **kw)
    val_ds = WindowDataset([rec], scenario_ids=ids[4:], stride=8, **kw)
    return train_ds, val_ds, norm
