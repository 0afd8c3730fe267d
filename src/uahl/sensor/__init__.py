"""The trained UAHL virtual sensor: one folder, one object (:class:`SensorBundle`), and the
streaming sensor that runs it on the car (:class:`VirtualSensor`).

``load(dir)`` / ``save(bundle, dir)`` read and write the folder (JSON and safetensors
only); :func:`batch_estimate` is the batch reference of every estimate; :mod:`.fit`
builds a sensor from data (``uahl fit``). Modules by job: :mod:`.bundle` (the folder, the
batch reference), :mod:`.stream` (:class:`VirtualSensor`; its answers to faults
:mod:`.stream_faults`), :mod:`.estimate` (:class:`Estimate`, the output of a tick),
:mod:`.faults` (input checks, :class:`Flag`, :class:`FaultConfig`), :mod:`.backends`
(the ML model in torch or onnxruntime), :mod:`.onnx_export` (``uahl export --onnx``).
"""

from uahl.sensor.bundle import (
    Baseline,
    SensorBundle,
    batch_estimate,
    batch_estimates,
    load,
    save,
)
from uahl.sensor.estimate import Estimate
from uahl.sensor.faults import FaultConfig, Flag
from uahl.sensor.stream import VirtualSensor

__all__ = [
    "Baseline",
    "Estimate",
    "FaultConfig",
    "Flag",
    "SensorBundle",
    "VirtualSensor",
    "batch_estimate",
    "batch_estimates",
    "load",
    "save",
]
