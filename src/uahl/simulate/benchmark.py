"""The embedded benchmark: scenario mix, batched simulation, sensors, recordings, files.

``generate_benchmark(config)`` plans a ReV-StED-like mix of scenarios (maneuver shares
by duration, five drivers, a wet share), simulates them in duration-sorted batches
(optionally in several processes), applies the sensor models and returns SI
:class:`~uahl.data.Recording` objects, several scenarios per recording (one driver and one
road condition per recording, like a test session). With ``out_dir`` it also writes one
ReV-StED-schema file per recording and ``manifest.json``.

Determinism: one seed → ``SeedSequence`` → the plan generator (scenario list, per-scenario
seeds) and the vehicle's sensor calibration; every scenario then draws from its own
``Generator(SeedSequence(scenario.seed))`` (plan, CAN timing, noise), so a scenario is
reproducible from the manifest alone and independent of the number of processes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Collection
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from uahl.atomic import jsonable
from uahl.data.recording import Recording, Scenario
from uahl.simulate.config import DURATION_RANGE, MANEUVER_NAMES, BenchmarkConfig
from uahl.simulate.drivers import DRIVERS
from uahl.simulate.guard import StableEnvelope, redrawn_seed
from uahl.simulate.maneuvers import ScenarioSpec, build_plan
from uahl.simulate.runner import ScenarioRun, simulate_batch
from uahl.simulate.sensors import (
    STAMP_MARGIN,
    VehicleCalibration,
    adma_correvit_steps,
    adma_every,
    apply_can_sensors,
    can_message_timing,
    correvit_streams,
    reference_sideslip,
)

SESSION_GAP = 600.0
"""s between recordings (a break between test sessions)."""
TRUTH_PREFIX = "sim_"
MIN_SCENARIO = 10.0
"""s, the shortest scenario: a maneuver's share of a tiny request is at least one."""


@dataclass
class SimulatedScenario:
    """One scenario after the sensors: inputs (SI, Eq. 15 order), reference β, truth."""

    spec: ScenarioSpec
    inputs: np.ndarray
    target: np.ndarray
    truth: dict[str, np.ndarray]
    info: dict
    raw: dict[str, dict[str, np.ndarray]]
    """Raw streams with times relative to the scenario start: ``correvit``, ``imu``,
    ``can_<group>`` (only with ``config.raw_streams``)."""


def plan_scenarios(config: BenchmarkConfig) -> list[ScenarioSpec]:
    """The scenario list: durations per maneuver share, drivers, wet/dry, seeds."""
    rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[0])
    total = config.hours * 3600.0
    budgets = _budgets(config.maneuver_mix, total)
    specs: list[tuple[str, float]] = []
    for maneuver in MANEUVER_NAMES:
        if maneuver not in budgets:
            continue
        budget = budgets[maneuver]
        lo, hi = DURATION_RANGE[maneuver]
        if config.max_scenario_duration is not None:
            hi = min(hi, config.max_scenario_duration)
            lo = min(lo, 0.8 * hi)
        count = max(1, int(round(budget / (0.5 * (lo + hi)))), math.ceil(budget / hi - 1e-9))
        durations = rng.uniform(lo, hi, count)
        durations *= budget / durations.sum()
        # Rescaling may push one past the cap: spread the excess over the others.
        for _ in range(5):
            over = np.maximum(durations - hi, 0.0)
            if over.sum() < 1e-9:
                break
            durations = np.minimum(durations, hi)
            durations += over.sum() * (durations < hi) / max(np.sum(durations < hi), 1)
        durations = np.maximum(durations, MIN_SCENARIO)
        specs += [(maneuver, float(round(d, 2))) for d in durations]
    order = rng.permutation(len(specs))
    driver_names = list(DRIVERS)
    n_wet = int(round(config.wet_fraction * len(specs)))
    wet = np.zeros(len(specs), dtype=bool)
    wet[rng.permutation(len(specs))[:n_wet]] = True
    out = []
    for rank, i in enumerate(order):
        maneuver, duration = specs[i]
        is_wet = bool(wet[rank])
        friction = rng.uniform(*(config.wet_friction if is_wet else config.dry_friction))
        out.append(ScenarioSpec(
            scenario_id=f"s{rank:04d}_{maneuver}",
            maneuver=maneuver,
            driver=driver_names[rank % len(driver_names)],
            friction=float(round(friction, 4)),
            wet=is_wet,
            duration=duration,
            seed=int(rng.integers(0, 2**62)),
        ))
    return _with_variations(out, config)


def _budgets(mix: dict[str, float], total: float) -> dict[str, float]:
    """Seconds per maneuver: its share of ``total``, at least one MIN_SCENARIO scenario,
    the others scaled down by what the short ones gained (the total stays)."""
    norm = sum(w for w in mix.values() if w > 0)
    budgets = {m: total * w / norm for m, w in mix.items() if w > 0}
    short = {m for m, b in budgets.items() if b < MIN_SCENARIO}
    rest = sum(b for m, b in budgets.items() if m not in short)
    if short and rest > 0:
        scale = max(rest - sum(MIN_SCENARIO - budgets[m] for m in short), 0.0) / rest
        budgets = {m: MIN_SCENARIO if m in short else b * scale for m, b in budgets.items()}
    return budgets


def session_groups(items: list, config: BenchmarkConfig, spec_of=lambda x: x
                   ) -> list[tuple[str, list]]:
    """Recordings (= test sessions) in order: one driver and one road condition each,
    ``config.scenarios_per_recording`` scenarios in plan order; ``(name, members)``."""
    groups: dict[tuple[str, bool], list] = {}
    for item in items:
        spec = spec_of(item)
        groups.setdefault((spec.driver, spec.wet), []).append(item)
    k = config.scenarios_per_recording
    out = []
    for (driver, wet), members in sorted(groups.items()):
        for c in range(0, len(members), k):
            out.append((f"sim_{len(out):03d}_{driver}_{'wet' if wet else 'dry'}",
                        members[c:c + k]))
    return out


def _with_variations(specs: list[ScenarioSpec], config: BenchmarkConfig) -> list[ScenarioSpec]:
    """Draw each session's tyre state and payload, then each scenario's tyre temperature
    drift and road slope (:class:`VariationParams`), from their own seed stream (so the
    plan itself does not depend on the variation settings)."""
    rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(3)[2])
    variation = {}
    for _, members in session_groups(specs, config):
        session = config.variation.draw_session(rng)
        for spec in members:
            variation[spec.scenario_id] = config.variation.draw_scenario(session, rng)
    return [replace(s, variation=variation[s.scenario_id]) for s in specs]


def _scenario_rngs(spec: ScenarioSpec) -> list[np.random.Generator]:
    """plan, timing, driver noise, sensor noise, Correvit noise."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(spec.seed).spawn(5)]


def _simulate_and_measure(specs: list[ScenarioSpec], config: BenchmarkConfig,
                          calibration: VehicleCalibration,
                          on_progress: Callable[[float], None] | None = None,
                          ) -> list[SimulatedScenario]:
    """One batch: plans, integration, sensors (runs in a worker process)."""
    dt, sub = config.dt, config.substeps
    row_dt = dt * sub
    rngs = [_scenario_rngs(s) for s in specs]
    plans = [build_plan(s, DRIVERS[s.driver], config.vehicle, r[0])
             for s, r in zip(specs, rngs, strict=True)]
    timings = [
        can_message_timing(int(round(s.duration * config.output_rate_hz)), config.sensors,
                           r[1], dt, row_dt)
        for s, r in zip(specs, rngs, strict=True)
    ]
    runs = simulate_batch(specs, plans, timings, [r[2] for r in rngs], config, on_progress)
    return [
        _measure(run, timing, r[3], r[4], config, calibration)
        for run, timing, r in zip(runs, timings, rngs, strict=True)
    ]


def _measure(run: ScenarioRun, timing, rng_sensor, rng_correvit, config: BenchmarkConfig,
             calibration: VehicleCalibration) -> SimulatedScenario:
    sensors, sub, dt = config.sensors, config.substeps, config.dt
    row_dt = dt * sub
    m = run.n_rows
    inputs = apply_can_sensors(run.can, run.truth["speed"], timing, config.vehicle, sensors,
                               calibration, rng_sensor, row_dt)
    # Correvit / IMU noise for every raw sample, shared by the reference and raw streams.
    n_steps = m * sub
    nvx, nvy, nr = correvit_streams(n_steps, n_steps // adma_every(sensors, dt), sensors,
                                    rng_correvit, dt)
    c = run.correvit
    step, qi = c["step"], c["imu_index"]
    target = reference_sideslip(c["vx_poi"] + nvx[step], c["vy_poi"] + nvy[step],
                                c["imu_yaw_rate"] + nr[qi], sensors)
    truth = {TRUTH_PREFIX + k: v for k, v in run.truth.items()}
    raw: dict[str, dict[str, np.ndarray]] = {}
    if config.raw_streams:
        raw = _raw_streams(run, timing, inputs, nvx, nvy, nr, config, rng_correvit)
    return SimulatedScenario(spec=run.spec, inputs=inputs, target=target, truth=truth,
                             info=run.plan.info, raw=raw)


def _raw_streams(run, timing, inputs, nvx, nvy, nr, config,
                 rng: np.random.Generator) -> dict[str, dict[str, np.ndarray]]:
    from uahl import signals
    from uahl.simulate.sensors import CAN_GROUPS

    sensors, dt = config.sensors, config.dt
    r = run.raw
    n_steps = len(r["correvit_vx_poi"])
    period = float(r["imu_period"])
    n_imu = len(r["imu_yaw_rate"])
    held = adma_correvit_steps(n_imu, dt, sensors)  # the Correvit sample each ADMA row holds
    out = {
        "correvit": {
            "time": np.arange(n_steps) * dt + sensors.correvit_latency - STAMP_MARGIN,
            "vx_poi": r["correvit_vx_poi"] + nvx[:n_steps],
            "vy_poi": r["correvit_vy_poi"] + nvy[:n_steps],
        },
        "imu": {
            "time": np.arange(n_imu) * period + sensors.adma_latency - STAMP_MARGIN,
            # Drawn after the reference's noise, so raw streams never change the 50 Hz data.
            **{f"acc_{axis}": r[f"imu_acc_{axis}"] + rng.normal(0, sensors.imu_acc_noise, n_imu)
               for axis in "xyz"},
            "roll_rate": r["imu_roll_rate"],
            "yaw_rate": r["imu_yaw_rate"] + nr[:n_imu],
            # The Correvit's PoI velocity as the ADMA records it (ext_vel_an_x/y).
            "ext_vel_x": r["correvit_vx_poi"][held] + nvx[held],
            "ext_vel_y": r["correvit_vy_poi"][held] + nvy[held],
        },
    }
    # CAN: the messages the 50 Hz rows received, at their receive times.
    columns = {
        "speedometer": ["speedometer"],
        "steering_wheel_angle": ["steering_wheel_angle"],
        "yaw_rate": ["yaw_rate"],
        "lateral_acceleration": ["lateral_acceleration"],
        "brake_pressure": ["brake_pressure"],
        "wheel_speeds": list(signals.WHEEL_SPEED_KEYS),
    }
    for g, group in enumerate(CAN_GROUPS):
        idx = timing.message_index[:, g]
        msgs, first_row = np.unique(idx, return_index=True)
        stream = {"time": timing.receive_time[g][msgs]}
        for key in columns[group]:
            stream[key] = inputs[first_row, signals.IDX[key]]
        out[f"can_{group}"] = stream
    return out


def _batches(specs: list[ScenarioSpec], batch_size: int) -> list[list[ScenarioSpec]]:
    """Duration-sorted batches (little padding); at least two when there is enough work,
    so that two processes can share it. Fixed by the config, not by the process count."""
    ordered = sorted(specs, key=lambda s: (s.duration, s.scenario_id))
    n_batches = max(math.ceil(len(ordered) / batch_size), 2 if len(ordered) >= 32 else 1)
    return [list(b) for b in np.array_split(np.array(ordered, dtype=object), n_batches)]


class _QueueProgress:
    """Picklable progress callback of a worker: puts (batch weight × fraction) on a queue."""

    def __init__(self, queue, weight: float) -> None:
        self.queue, self.weight = queue, weight

    def __call__(self, fraction: float) -> None:
        self.queue.put(self.weight * fraction)


def simulate_scenarios(
    specs: list[ScenarioSpec],
    config: BenchmarkConfig,
    *,
    workers: int = 1,
    on_progress: Callable[[float], None] | None = None,
) -> list[SimulatedScenario]:
    """Simulate and measure ``specs``; results in the order of ``specs``.

    ``on_progress(fraction)`` receives increments of the fraction of the total work done
    (they sum to ≈ 1), also from worker processes.
    """
    calibration = VehicleCalibration.draw(
        config.sensors, np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
    )
    batches = _batches(specs, config.batch_size)
    # A batch costs about its longest scenario's duration (all run in lockstep).
    cost = np.array([max(s.duration for s in b) for b in batches])
    weights = cost / cost.sum()
    results: dict[str, SimulatedScenario] = {}
    if workers <= 1 or len(batches) == 1:
        for batch, w in zip(batches, weights, strict=True):
            callback = None if on_progress is None else (lambda f, w=w: on_progress(w * f))
            for res in _simulate_and_measure(batch, config, calibration, callback):
                results[res.spec.scenario_id] = res
    else:
        import multiprocessing
        import queue as queue_module

        with multiprocessing.Manager() as manager, ProcessPoolExecutor(
            max_workers=workers
        ) as pool:
            progress_queue = manager.Queue() if on_progress is not None else None
            futures = [
                pool.submit(_simulate_and_measure, b, config, calibration,
                            None if progress_queue is None else _QueueProgress(progress_queue, w))
                for b, w in zip(batches, weights, strict=True)
            ]
            pending = set(futures)
            while pending:
                done = {f for f in pending if f.done()}
                pending -= done
                if progress_queue is not None:
                    try:
                        while True:
                            on_progress(progress_queue.get(timeout=0.2 if pending else 0))
                    except queue_module.Empty:
                        pass
                elif pending:
                    next(iter(pending)).result()
            for fut in futures:
                for res in fut.result():
                    results[res.spec.scenario_id] = res
    return [results[s.scenario_id] for s in specs]


def simulate_guarded(specs: list[ScenarioSpec], config: BenchmarkConfig, *, workers: int = 1,
                     on_progress: Callable[[float], None] | None = None,
                     ) -> tuple[list[SimulatedScenario], list[dict]]:
    """:func:`simulate_scenarios` behind the loss-of-control guard (:mod:`uahl.simulate.guard`).

    A scenario that leaves the car's stable envelope is simulated again with a re-drawn
    seed, up to ``config.guard.redraws`` times, then dropped. Returns the kept scenarios
    (in the order of ``specs``) and one note per re-draw or drop (scenario, maneuver,
    driver, seed, reason, action, new seed).
    """
    envelope = StableEnvelope.of(config.vehicle, config.guard)
    rate = config.output_rate_hz
    results = simulate_scenarios(specs, config, workers=workers, on_progress=on_progress)
    final = {r.spec.scenario_id: r for r in results}
    original_seed = {s.scenario_id: s.seed for s in specs}

    def outside(runs):
        return [(r, reason) for r in runs
                if (reason := envelope.violation(r.truth, r.spec.friction, rate)) is not None]

    notes: list[dict] = []
    failing = outside(results)
    for attempt in range(1, config.guard.redraws + 1):
        if not failing:
            break
        retry = [replace(r.spec, seed=redrawn_seed(original_seed[r.spec.scenario_id], attempt))
                 for r, _ in failing]
        redone = simulate_scenarios(retry, config, workers=workers)
        for (old, reason), new in zip(failing, redone, strict=True):
            notes.append(_guard_note(old.spec, reason, "re-drawn", new.spec.seed))
            final[new.spec.scenario_id] = new
        failing = outside(redone)
    for old, reason in failing:
        notes.append(_guard_note(old.spec, reason, "dropped", None))
        del final[old.spec.scenario_id]
    return [final[s.scenario_id] for s in specs if s.scenario_id in final], notes


def _guard_note(spec: ScenarioSpec, reason: str, action: str, new_seed: int | None) -> dict:
    return {"scenario_id": spec.scenario_id, "maneuver": spec.maneuver, "driver": spec.driver,
            "wet": spec.wet, "seed": spec.seed, "reason": reason, "action": action,
            "new_seed": new_seed}


def _assemble(simulated: list[SimulatedScenario], config: BenchmarkConfig) -> list[Recording]:
    """Group scenarios into recordings: one driver and one road condition per session."""
    recordings = []
    start = config.start_time
    row_dt = 1.0 / config.output_rate_hz
    for name, chunk in session_groups(simulated, config, lambda sc: sc.spec):
        n = sum(len(s.target) for s in chunk)
        scenarios, row = [], 0
        for s in chunk:
            scenarios.append(Scenario(
                scenario_id=s.spec.scenario_id, start=row, stop=row + len(s.target),
                maneuver=s.spec.maneuver, driver=s.spec.driver,
                friction=s.spec.friction, wet=s.spec.wet, seed=s.spec.seed,
            ))
            row += len(s.target)
        extra = {key: np.concatenate([s.truth[key] for s in chunk]) for key in chunk[0].truth}
        rec = Recording(
            name=name,
            time=start + np.arange(n) * row_dt,
            inputs=np.concatenate([s.inputs for s in chunk]),
            target=np.concatenate([s.target for s in chunk]),
            scenarios=tuple(scenarios),
            source=f"uahl.simulate seed={config.seed}",
            extra=extra,
        )
        recordings.append(rec)
        start += n * row_dt + SESSION_GAP
    return recordings


def raw_streams_of(recording: Recording, simulated: list[SimulatedScenario]
                   ) -> dict[str, dict[str, np.ndarray]]:
    """The raw streams of a recording, on the recording's absolute time axis."""
    by_id = {s.spec.scenario_id: s for s in simulated}
    out: dict[str, list[dict[str, np.ndarray]]] = {}
    for sc in recording.scenarios:
        t0 = recording.time[sc.start]
        for name, stream in by_id[sc.scenario_id].raw.items():
            shifted = dict(stream)
            shifted["time"] = stream["time"] + t0
            out.setdefault(name, []).append(shifted)
    return {
        name: {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        for name, parts in out.items()
    }


@dataclass
class Benchmark:
    """The result of :func:`generate_benchmark_full`."""

    config: BenchmarkConfig
    specs: list[ScenarioSpec]
    """The scenarios kept (re-drawn ones with their new seed)."""
    recordings: list[Recording]
    simulated: list[SimulatedScenario]
    guard: list[dict] = field(default_factory=list)
    """One note per scenario the loss-of-control guard re-drew or dropped."""


def generate_benchmark_full(config: BenchmarkConfig, *, workers: int = 1,
                            on_progress: Callable[[float], None] | None = None) -> Benchmark:
    """Plan, simulate behind the loss-of-control guard and assemble; keeps the specs and
    per-scenario results (raw streams) and the guard's notes."""
    simulated, notes = simulate_guarded(plan_scenarios(config), config, workers=workers,
                                        on_progress=on_progress)
    return Benchmark(config=config, specs=[s.spec for s in simulated],
                     recordings=_assemble(simulated, config), simulated=simulated, guard=notes)


def generate_benchmark(
    config: BenchmarkConfig | str = "small",
    out_dir: str | os.PathLike | None = None,
    *,
    seed: int | None = None,
    workers: int = 1,
    file_format: str = "csv",
    include_truth: bool | Collection[str] = False,
) -> list[Recording]:
    """Generate the benchmark; SI recordings with scenarios (and files when ``out_dir``).

    ``config``: a :class:`BenchmarkConfig` or a preset name (``"small"``, ``"default"``);
    ``seed`` overrides the config's seed. Each recording's ``extra`` holds the exact
    simulator states (``sim_beta``, ``sim_vx``, ``sim_vy``, ``sim_yaw_rate``,
    ``sim_lat_acc_cog``, ``sim_roll``, ``sim_speed``, …), SI; ``include_truth`` writes
    them into the files too (True: all; or the names given, e.g. ``(EXACT_BETA,)``).
    """
    if isinstance(config, str):
        config = BenchmarkConfig.preset(config)
    if seed is not None:
        config = replace(config, seed=seed)
    bench = generate_benchmark_full(config, workers=workers)
    if out_dir is not None:
        write_benchmark(bench, out_dir, file_format=file_format, include_truth=include_truth)
    return bench.recordings


def write_benchmark(bench: Benchmark, out_dir: str | os.PathLike, *, file_format: str = "csv",
                    include_truth: bool | Collection[str] = False) -> Path:
    """One ReV-StED file per recording, ``manifest.json`` (written last), raw streams under
    ``raw/``."""
    from uahl.data.io import write_revsted
    from uahl.data.manifest import MANIFEST_NAME, DatasetManifest, RecordingEntry, write_manifest

    if file_format not in ("csv", "parquet"):
        raise ValueError(f"file_format must be 'csv' or 'parquet', got {file_format!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Each file is atomic; the manifest goes first and comes back last, so a run that
    # dies while overwriting a dataset never leaves an old manifest over new files.
    (out / MANIFEST_NAME).unlink(missing_ok=True)
    entries = []
    for rec in bench.recordings:
        file = f"{rec.name}.{file_format}"
        write_revsted(rec, out / file, include_extra=include_truth)
        entries.append(RecordingEntry(file=file, scenarios=list(rec.scenarios)))
        if bench.config.raw_streams:
            _write_raw(raw_streams_of(rec, bench.simulated), out / "raw" / rec.name)
    info = {s.spec.scenario_id: jsonable({**s.info,
                                           "vehicle_variation": s.spec.variation.to_dict()})
            for s in bench.simulated}
    manifest = DatasetManifest(
        recordings=entries,
        seed=bench.config.seed,
        vehicle={"name": bench.config.vehicle_name, **bench.config.vehicle.to_dict()},
        simulator={
            "generator": "uahl.simulate",
            "config": jsonable(bench.config.to_dict()),
            "drivers": {k: d.to_dict() for k, d in DRIVERS.items()},
            "scenario_info": info,
            "guard": jsonable(bench.guard),
        },
    )
    return write_manifest(out, manifest)


def _write_raw(streams: dict[str, dict[str, np.ndarray]], folder: Path) -> None:
    import pandas as pd

    from uahl.atomic import atomic_path

    folder.mkdir(parents=True, exist_ok=True)
    for name, stream in streams.items():
        with atomic_path(folder / f"{name}.parquet") as tmp:
            pd.DataFrame(stream).to_parquet(tmp, index=False)
