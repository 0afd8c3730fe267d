"""The trained UAHL virtual sensor: one folder, one object (:class:`SensorBundle`).

``load(dir)`` / ``save(bundle, dir)`` read and write the folder (JSON and safetensors
only); :func:`batch_estimate` is the batch reference of every estimate; :mod:`.fit`
builds a sensor from data (``uahl fit``).
"""

from uahl.sensor.bundle import (
    Baseline,
    SensorBundle,
    batch_estimate,
    batch_estimates,
    load,
    save,
)

__all__ = ["Baseline", "SensorBundle", "batch_estimate", "batch_estimates", "load", "save"]
