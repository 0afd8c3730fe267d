"""ReV-StED-shaped vehicle simulator: the embedded benchmark dataset.

``generate_benchmark(config_or_preset, out_dir=None, seed=None)`` returns SI
:class:`uahl.data.Recording` objects with scenarios (and writes ReV-StED files plus
``manifest.json`` when ``out_dir`` is given). See docs/simulate.md.
"""

from uahl.simulate.benchmark import generate_benchmark, generate_benchmark_full, write_benchmark
from uahl.simulate.config import (
    BenchmarkConfig,
    SensorParams,
    SimVehicle,
    TyreParams,
    VariationParams,
    VehicleVariation,
)
from uahl.simulate.replay import replay
from uahl.simulate.vehicles import VEHICLES, VehiclePreset, benchmark_config, vehicle_preset

__all__ = [
    "BenchmarkConfig",
    "SensorParams",
    "SimVehicle",
    "TyreParams",
    "VEHICLES",
    "VariationParams",
    "VehiclePreset",
    "VehicleVariation",
    "benchmark_config",
    "generate_benchmark",
    "generate_benchmark_full",
    "replay",
    "vehicle_preset",
    "write_benchmark",
]
