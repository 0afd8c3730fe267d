"""Dataset manifest: which files form a dataset and where its scenarios lie.

``manifest.json`` sits in the dataset folder. It lists each recording file with its
scenario boundaries (row indices into that file, ``[start, stop)``) and metadata
(maneuver, driver, friction, wet, seed), plus the vehicle and generator parameters of a
simulated dataset. Real ReV-StED files come without one; then every file is one scenario.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from uahl.atomic import write_text_atomic
from uahl.data.recording import Scenario
from uahl.errors import DataError

MANIFEST_NAME = "manifest.json"
FORMAT = "uahl-dataset/1"


@dataclass
class RecordingEntry:
    """One recording file of the dataset (path relative to the dataset folder)."""

    file: str
    scenarios: list[Scenario] = field(default_factory=list)


@dataclass
class DatasetManifest:
    recordings: list[RecordingEntry]
    seed: int | None = None
    vehicle: dict[str, Any] = field(default_factory=dict)
    simulator: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "seed": self.seed,
            "vehicle": self.vehicle,
            "simulator": self.simulator,
            "recordings": [
                {"file": r.file, "scenarios": [asdict(s) for s in r.scenarios]}
                for r in self.recordings
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "<dict>") -> DatasetManifest:
        if data.get("format") != FORMAT:
            raise DataError(
                f"unsupported manifest format {data.get('format')!r}, expected {FORMAT!r}",
                file=source,
            )
        recordings = []
        try:
            for i, entry in enumerate(data["recordings"]):
                scenarios = []
                for s in entry.get("scenarios", []):
                    try:
                        scenarios.append(Scenario(**s))
                    except (TypeError, ValueError) as exc:
                        raise DataError(
                            f"recording {i} ({entry.get('file')}): bad scenario {s!r}: {exc}",
                            file=source,
                        ) from exc
                recordings.append(RecordingEntry(file=str(entry["file"]), scenarios=scenarios))
        except (KeyError, TypeError) as exc:
            raise DataError(f"malformed manifest: missing {exc}", file=source) from exc
        return cls(
            recordings=recordings,
            seed=data.get("seed"),
            vehicle=dict(data.get("vehicle") or {}),
            simulator=dict(data.get("simulator") or {}),
        )


def write_manifest(directory: str | os.PathLike, manifest: DatasetManifest) -> Path:
    """Write ``manifest.json`` into ``directory`` atomically; returns its path."""
    path = Path(directory) / MANIFEST_NAME
    write_text_atomic(path, json.dumps(manifest.to_dict(), indent=2) + "\n")
    return path


def read_manifest(directory: str | os.PathLike) -> DatasetManifest:
    path = Path(directory) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError("no manifest.json in this dataset folder", file=str(path)) from None
    except json.JSONDecodeError as exc:
        raise DataError(f"invalid JSON: {exc}", file=str(path)) from exc
    return DatasetManifest.from_dict(data, source=str(path))
