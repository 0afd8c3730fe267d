"""A fleet run's settings and records as data: the sensor to load, how to read each drive,
a drive, what it gave (:mod:`uahl.evaluation.fleet`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from uahl.atomic import jsonable
from uahl.errors import ConfigError, DataError

#: Hidden folder of per-drive records under the output folder.
STATE_DIR = ".uahl-fleet"
SUMMARY_NAME = "summary.csv"
#: Suffixes of the drives the default pattern picks up (CSV, Parquet, vehicle logs).
DRIVE_SUFFIXES = (".csv", ".parquet", ".pq", ".mf4", ".mdf", ".blf", ".asc")
#: Rows of the terminal table before "… more in summary.csv".
TABLE_ROWS = 20
_RECORD_FORMAT = "uahl-fleet-drive/1"


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class SensorSpec:
    """How to build the sensor: what ``uahl run`` passes to :meth:`VirtualSensor.load`."""

    sensor_dir: str
    backend: str = "torch"
    fusion: str | None = None
    onnx_dir: str | None = None
    ml_every: int = 1
    adapt: bool = False

    def build(self):
        """The sensor, on one torch thread (a sensor's latency; as ``uahl run``)."""
        import torch

        from uahl.sensor import VirtualSensor

        torch.set_num_threads(1)
        kwargs: dict = {"ml_every": self.ml_every, "adapt": self.adapt}
        if self.onnx_dir is not None:
            kwargs["onnx_dir"] = self.onnx_dir
        return VirtualSensor.load(self.sensor_dir, backend=self.backend, fusion=self.fusion,
                                  **kwargs)  # fmt: skip

    def check(self) -> None:
        """The errors :meth:`build` would raise for the folder and the names, without
        building (the workers build): a bundle that does not load, an unknown fusion, a
        missing ONNX export."""
        from uahl.sensor import load
        from uahl.sensor.backends import MANIFEST, require_onnx

        bundle = load(self.sensor_dir, baselines=False)
        if self.fusion is not None and self.fusion not in bundle.fusions:
            raise ConfigError(f"unknown fusion {self.fusion!r}; the bundle has "
                              f"{sorted(bundle.fusions)}")  # fmt: skip
        if self.backend == "onnx":
            require_onnx()
            onnx_dir = Path(self.onnx_dir or Path(self.sensor_dir) / "onnx")
            if not (onnx_dir / MANIFEST).is_file():
                raise DataError("no ONNX export here (run `uahl export SENSOR_DIR --onnx DIR`)",
                                file=str(onnx_dir))  # fmt: skip


@dataclass(frozen=True)
class ReadOptions:
    """How to read each drive: ``uahl run``'s ``--strict``, ``--map``, ``--dbc``, ``--gaps``."""

    strict: bool = False
    channel_map: str | None = None
    dbc: str | None = None
    gaps: str = "error"


@dataclass(frozen=True)
class Drive:
    """One drive: its name (the output's path below OUT without ``.csv``), its file and
    its output CSV."""

    name: str
    source: str
    out: str


@dataclass
class DriveResult:
    """What one drive gave (``status``: ``ok``, ``failed`` or ``pending``: not run yet)."""

    drive: str
    file: str
    status: str
    error: str = ""
    rows: int = 0
    duration_s: float = math.nan
    """Seconds of driving replayed: rows × the 20 ms tick."""
    flagged: int = 0
    flags: dict[str, int] = field(default_factory=dict)
    restarts: int = 0
    dropped: int = 0
    scored: int = 0
    """Ticks with a reference β (those the MAE and coverage are over)."""
    mae_deg: float = math.nan
    coverage90: float = math.nan
    warnings: list[str] = field(default_factory=list)
    adaptation: dict[str, float] = field(default_factory=dict)
    seconds: float = math.nan
    """Wall-clock seconds the drive took (reading, replay, writing)."""
    worker: str = ""
    resumed: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        return jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict) -> DriveResult:
        names = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in names}
        for key in ("duration_s", "mae_deg", "coverage90", "seconds"):
            if values.get(key) is None:
                values[key] = math.nan
        return cls(**values)
