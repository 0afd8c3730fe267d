"""A simulated stand-in for the full ReV-StED: seven recordings named and shaped like it.

``uahl simulate --layout revsted`` writes ``ReVSTED_recording_1`` … ``_7`` with the real
recordings' rows (48 381 … 41 261, 938 324 in all; ``--hours`` scales every length
alike for quick runs), in the full dataset's schema (``Yawrate_obd``,
``Correvit_vehiclesideslip_angle_COG``, …; km/h, deg, deg/s, ``LatAcc_obd`` with the SAE
sign) and with what the real data make a loader and the identification expect
(docs/revsted-facts in the shared facts):

- the steering wheel's zero offset (10.9° by default, configurable): the stored angle
  reads θ_sw + θ_0, not offset-corrected;
- the speedometer about 1 % above the true speed (gain 0.75–1.15 %), the wheel speeds
  3.5 % below it;
- timestamp gaps where the real recordings have them (recording 5: 686 frames missing in
  the part that becomes train, 208 in validation; recording 6: 29 in test), rows deleted
  so that the stored rows keep the real counts;
- recording 6 (78 % of the time-continuous test part) driven at low speed only (the
  real one never exceeds 26 km/h in test), the others with the embedded benchmark's mix;
- recordings 6 and 7 recorded before 4 and 5 (index order is not date order).

No ``manifest.json`` is written (the real download has none); ``layout.json`` says what
was simulated. The data therefore load, split (time-continuous by default), fit and
evaluate exactly as the real files would.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from uahl import signals
from uahl.atomic import write_text_atomic
from uahl.config import Config, Constraints, Interval, Options, Predicate, positive
from uahl.data.continuous import REVSTED_LENGTHS
from uahl.data.recording import Recording
from uahl.signals import DEG, KMH
from uahl.simulate.benchmark import plan_scenarios, simulate_scenarios
from uahl.simulate.config import DEFAULT_MIX, BenchmarkConfig
from uahl.simulate.vehicles import VEHICLES, benchmark_config

#: The low-speed maneuvers of the embedded benchmark (none faster than ≈ 22 km/h).
LOW_SPEED_MIX = {k: DEFAULT_MIX[k] for k in (
    "slow_circle", "stop_and_go", "slow_figure_eight", "slow_slalom", "slow_lane_change",
    "turnaround")}  # fmt: skip

#: Gaps as (position as a share of the recording's rows, frames missing) per recording,
#: where the real recordings have them (the frames scale with the lengths).
REVSTED_GAPS: dict[str, tuple[tuple[float, int], ...]] = {
    "ReVSTED_recording_5": ((0.37, 686), (0.87, 208)),
    "ReVSTED_recording_6": ((0.62, 29),),
}

#: Days after 2024-07-29 00:00 UTC on which each recording starts (6 and 7 before 4 and 5).
START_DAY = {"ReVSTED_recording_1": 1.40, "ReVSTED_recording_2": 2.40,
             "ReVSTED_recording_3": 3.40, "ReVSTED_recording_4": 14.40,
             "ReVSTED_recording_5": 16.40, "ReVSTED_recording_6": 9.55,
             "ReVSTED_recording_7": 9.40}  # fmt: skip
EPOCH_2024_07_29 = 1_722_211_200.0
REAL_HOURS = sum(REVSTED_LENGTHS.values()) / signals.SAMPLE_RATE_HZ / 3600.0
LAYOUT_FILE = "layout.json"


@dataclass(frozen=True)
class RevstedLayout(Config):
    """What ``uahl simulate --layout revsted`` writes (module docstring)."""

    seed: int = 0
    hours: float | None = None
    """Total duration; None: the real lengths (5.21 h). Every length is scaled alike."""
    steering_offset: float = 10.9 * DEG
    """θ_0, rad: the stored steering wheel angle is the true one plus this."""
    speedometer_gain_range: tuple[float, float] = (0.0075, 0.0115)
    """The speedometer's relative over-reading, drawn once for the car."""
    wheel_speed_gain: float = -0.035
    """Relative error of all four wheel speeds against the true ones."""
    gaps: bool = True
    vehicle: str = "smart_fortwo"
    low_speed: tuple[str, ...] = ("ReVSTED_recording_6",)
    """Recordings driven with the low-speed maneuvers only."""

    _constraints: ClassVar[Constraints] = {
        "seed": [Interval(int, 0, None)],
        "hours": [None, positive()],
        "steering_offset": [Interval(float, -30 * DEG, 30 * DEG)],
        "speedometer_gain_range": [Predicate(
            lambda v: len(v) == 2 and 0 <= v[0] <= v[1] < 0.1, "a (low, high) pair in [0, 0.1)")],
        "wheel_speed_gain": [Interval(float, -0.2, 0.2)],
        "gaps": [bool],
        "vehicle": [Options(tuple(VEHICLES))],
        "low_speed": [Predicate(lambda v: set(v) <= set(REVSTED_LENGTHS),
                                "names among ReVSTED_recording_1 … _7")],
    }  # fmt: skip

    @property
    def scale(self) -> float:
        return 1.0 if self.hours is None else self.hours / REAL_HOURS

    def lengths(self) -> dict[str, int]:
        """Rows of every recording (the real ones, scaled; at least 2 windows' worth)."""
        return {name: max(int(round(n * self.scale)), 300) for name, n in REVSTED_LENGTHS.items()}

    def gaps_of(self, name: str) -> list[tuple[int, int]]:
        """(row before which frames are missing, frames) of a recording."""
        if not self.gaps:
            return []
        n = self.lengths()[name]
        return [(int(share * n), max(int(round(frames * self.scale)), 1))
                for share, frames in REVSTED_GAPS.get(name, ())]  # fmt: skip


def _base_config(layout: RevstedLayout) -> BenchmarkConfig:
    """The embedded benchmark's car and sensors, with this layout's sensor errors.

    The per-scenario steering offset and the wheel radius spread of the benchmark are
    turned off: the layout applies one offset and one wheel-speed gain to the whole car.
    """
    base = benchmark_config("default", layout.vehicle, seed=layout.seed)
    sensors = replace(base.sensors, steering_offset_max=0.0, wheel_radius_error_max=0.005,
                      speedometer_gain_range=tuple(layout.speedometer_gain_range),
                      speedometer_offset_range=(0.0, 0.1 * KMH))  # fmt: skip
    return replace(base, sensors=sensors)


def plan_layout(layout: RevstedLayout) -> dict[str, list]:
    """The scenario specs of every recording, in plan order, just long enough."""
    base = _base_config(layout)
    rate = base.output_rate_hz
    plans = {}
    for i, (name, n) in enumerate(layout.lengths().items(), 1):
        needed = n + sum(frames for _, frames in layout.gaps_of(name))
        mix = LOW_SPEED_MIX if name in layout.low_speed else DEFAULT_MIX
        config = replace(base, seed=16 * layout.seed + i, maneuver_mix=dict(mix),
                         hours=(1.03 * needed / rate + 20.0) / 3600.0)  # fmt: skip
        chosen, rows = [], 0
        for spec in plan_scenarios(config):
            if rows >= needed:
                break
            chosen.append(replace(spec, scenario_id=f"r{i}_{spec.scenario_id}"))
            rows += int(round(spec.duration * rate))
        plans[name] = chosen
    return plans


def _requantise(x: np.ndarray, resolution: float) -> np.ndarray:
    return np.round(x / resolution) * resolution + 0.0  # + 0.0 turns -0.0 into 0.0


def _assemble(name: str, parts: list, layout: RevstedLayout, config: BenchmarkConfig,
              include_truth: bool) -> Recording:  # fmt: skip
    """One recording: scenarios concatenated, the car's errors applied, the gaps cut."""
    n = layout.lengths()[name]
    gaps = layout.gaps_of(name)
    needed = n + sum(frames for _, frames in gaps)
    inputs = np.concatenate([p.inputs for p in parts])[:needed]
    if inputs.shape[0] < needed:
        raise RuntimeError(f"{name}: planned {inputs.shape[0]} rows, need {needed}")
    target = np.concatenate([p.target for p in parts])[:needed]
    sensors = config.sensors
    sw = inputs[:, signals.I_STEERING] + layout.steering_offset
    inputs[:, signals.I_STEERING] = _requantise(sw, sensors.steering_resolution)
    for j in signals.I_WHEELS:
        v = inputs[:, j] * (1.0 + layout.wheel_speed_gain)
        inputs[:, j] = np.maximum(_requantise(v, sensors.wheel_speed_resolution), 0.0)
    time = EPOCH_2024_07_29 + 86_400.0 * START_DAY[name] + np.arange(needed) / config.output_rate_hz
    keep = np.ones(needed, dtype=bool)
    shift = 0
    for row, frames in gaps:  # frames missing before stored row `row`
        keep[row + shift : row + shift + frames] = False
        shift += frames
    extra = {}
    if include_truth:
        extra = {k: np.concatenate([p.truth[k] for p in parts])[:needed][keep]
                 for k in parts[0].truth}  # fmt: skip
    return Recording(name=name, time=time[keep], inputs=inputs[keep], target=target[keep],
                     source=f"uahl.simulate --layout revsted seed={layout.seed}",
                     extra=extra)  # fmt: skip


def generate_layout(
    layout: RevstedLayout | None = None,
    *,
    workers: int = 1,
    include_truth: bool | Collection[str] = False,
    on_progress: Callable[[float], None] | None = None,
) -> list[Recording]:
    """The seven recordings in index order (SI; see the module docstring)."""
    layout = layout or RevstedLayout()
    config = _base_config(layout)
    plans = plan_layout(layout)
    specs = [s for chosen in plans.values() for s in chosen]
    simulated = simulate_scenarios(specs, config, workers=workers, on_progress=on_progress)
    by_id = {s.spec.scenario_id: s for s in simulated}
    return [_assemble(name, [by_id[s.scenario_id] for s in chosen], layout, config,
                      include_truth) for name, chosen in plans.items()]  # fmt: skip


def write_layout(
    recordings: list[Recording],
    out_dir: str | os.PathLike,
    layout: RevstedLayout,
    *,
    file_format: str = "csv",
    include_truth: bool | Collection[str] = False,
) -> Path:
    """One file per recording in the full dataset's schema, then ``layout.json``."""
    from uahl.data.io import write_revsted

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for rec in recordings:
        write_revsted(rec, out / f"{rec.name}.{file_format}", include_extra=include_truth)
    info = {
        "generator": "uahl.simulate --layout revsted",
        "layout": _jsonable(asdict(layout)),
        "steering_offset_deg": layout.steering_offset / DEG,
        "rows": {r.name: len(r) for r in recordings},
        "gaps": {name: [{"before_row": row, "frames": frames} for row, frames in
                        layout.gaps_of(name)] for name in REVSTED_GAPS},
    }  # fmt: skip
    write_text_atomic(out / LAYOUT_FILE, json.dumps(info, indent=2) + "\n")
    return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


def summary(recordings: list[Recording], layout: RevstedLayout) -> str:
    """What was written, one line per recording (the CLI's output)."""
    total = sum(len(r) for r in recordings)
    lines = [f"{len(recordings)} recordings, {total} rows "
             f"({total / signals.SAMPLE_RATE_HZ / 3600:.2f} h; the real ReV-StED: "
             f"{sum(REVSTED_LENGTHS.values())} rows), steering offset "
             f"{layout.steering_offset / DEG:.2f}°"]  # fmt: skip
    for rec in recordings:
        gaps = layout.gaps_of(rec.name)
        speed = rec.inputs[:, signals.I_SPEEDOMETER] / KMH
        gap_text = f", gaps {sum(f for _, f in gaps)} frame(s)" if gaps else ""
        lines.append(f"  {rec.name}: {len(rec)} rows, speedometer ≤ {speed.max():.1f} km/h"
                     f"{gap_text}")  # fmt: skip
    return "\n".join(lines)
