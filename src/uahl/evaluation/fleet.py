"""A fleet of drives through the streaming sensor (``uahl run SENSOR_DIR FOLDER``).

Every drive of a folder is replayed as ``uahl run SENSOR_DIR FILE`` replays one file
(:mod:`uahl.sensor.replay`): the same reading (as logged, or ``strict``), the same
distribution checks and the same CSV, byte for byte, into ``OUT/<drive>.csv``, where
``<drive>`` is the file's path below the folder without its suffix.

Engines (:func:`run_fleet`):

* ``workers=1``: in this process;
* ``workers=N``: a local process pool (``concurrent.futures``, spawned processes); each
  worker loads the sensor once, in the pool's initializer, and replays drive after drive
  with it (:meth:`VirtualSensor.reset` between drives, a fresh online adaptation with
  ``adapt``);
* ``scheduler=ADDRESS``: a Dask distributed cluster (the optional extra ``uahl[fleet]``);
  each worker thread loads the sensor on its first drive and keeps it
  (:func:`worker_sensor`). Paths must be the same on every machine (shared storage).

What a drive gave is a :class:`DriveResult`: its rows, seconds of driving, flags by kind
and, where it has a reference β, the MAE (:func:`uahl.metrics.point_metrics`) and the
90 % coverage (:func:`uahl.evaluation.scores.coverage`, with each tick's own predictive:
Gaussian or Student-t) over every tick that has one; the definitions of ``uahl
evaluate``. A drive that cannot be read or replayed is a failed result with its one-line
error; the others go on.

State, for resuming: the main process writes ``OUT/.uahl-fleet/<drive>.json`` (the
result and a fingerprint of the drive file, the sensor folder and the settings) after
the drive's CSV, both atomically (:mod:`uahl.atomic`), and rewrites ``OUT/summary.csv``
after every drive. ``resume=True`` skips a drive whose record is ``ok``, whose
fingerprint is unchanged and whose CSV is there; everything else runs (again). A run
stopped anywhere therefore loses nothing and duplicates nothing: a drive is done, with
its CSV and its one summary row, or it runs again and replaces what it left.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import signal
import socket
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uahl.atomic import atomic_path
from uahl.errors import ConfigError, DataWarning, UahlError
from uahl.evaluation.fleet_records import (
    _drive_fingerprint,
    _read_done,
    _remove_leftovers,
    _write_record,
    settings_fingerprint,
    write_summary,
)
from uahl.evaluation.fleet_settings import (
    DRIVE_SUFFIXES,
    SUMMARY_NAME,
    Drive,
    DriveResult,
    ReadOptions,
    SensorSpec,
)


# ----------------------------------------------------------------------------- drives
def find_drives(folder: str | os.PathLike, out_dir: str | os.PathLike,
                pattern: str | None = None) -> list[Drive]:  # fmt: skip
    """The drives of ``folder``: files matching ``pattern`` (a glob below the folder; ``**``
    recurses), by default every CSV, Parquet and vehicle-log file directly in it. Hidden
    files and anything under ``out_dir`` are left out. Sorted by name."""
    folder, out_dir = Path(folder), Path(out_dir)
    if folder.resolve() == out_dir.resolve():
        raise ConfigError(f"--out {out_dir} is the folder of drives: give another folder")
    try:
        candidates = sorted(folder.glob(pattern) if pattern else folder.iterdir())
    except (ValueError, NotImplementedError) as exc:  # e.g. an absolute pattern
        raise ConfigError(f"--glob {pattern!r}: {exc}") from exc
    out_root = out_dir.resolve()
    drives: dict[str, Drive] = {}
    sources: dict[str, Path] = {}
    for path in candidates:
        rel = path.relative_to(folder)
        if not path.is_file() or any(part.startswith(".") for part in rel.parts):
            continue
        if pattern is None and path.suffix.lower() not in DRIVE_SUFFIXES:
            continue
        if path.resolve().is_relative_to(out_root):
            continue
        name = rel.with_suffix("").as_posix()
        if name in sources:
            raise ConfigError(
                f"{sources[name].name} and {path.name} would both write {name}.csv: choose "
                f"one with --glob (e.g. --glob '*{path.suffix}')")  # fmt: skip
        if name == Path(SUMMARY_NAME).stem:
            raise ConfigError(f"a drive named {name!r} would replace {SUMMARY_NAME}: rename "
                              f"{path} or leave it out with --glob")  # fmt: skip
        sources[name] = path
        drives[name] = Drive(name, str(path.resolve()), str(out_dir / f"{name}.csv"))
    if not drives:
        what = f"matching {pattern!r}" if pattern else f"({', '.join(DRIVE_SUFFIXES)})"
        raise ConfigError(f"no drives in {folder} {what}")
    return list(drives.values())


# ----------------------------------------------------------------------------- one drive
def csv_cell(value) -> str:
    """A CSV cell as ``uahl run`` writes it, one drive or a folder of them."""
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    return "nan" if math.isnan(value) else f"{value:.7g}"


def csv_line(row: dict, time_digits: int = 4) -> list[str]:
    """One estimate row's CSV cells (time to ``time_digits`` decimals)."""
    return [f"{row['time']:.{time_digits}f}" if k == "time" else csv_cell(v)
            for k, v in row.items()]


def one_line(exc: BaseException) -> str:
    """An error as one line: a user's error as it reads, anything else with its type."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, UahlError):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def drive_scores(beta: np.ndarray, variance: np.ndarray, nu: np.ndarray,
                 truth: np.ndarray) -> tuple[int, float, float]:  # fmt: skip
    """(ticks scored, MAE in degrees, 90 % coverage) over the ticks with a reference β
    (SI arrays; ``nu`` ∞ for a Gaussian tick): the definitions of ``uahl evaluate``."""
    from uahl.evaluation.scores import Prediction, coverage
    from uahl.metrics import point_metrics

    has = np.isfinite(truth)
    n = int(has.sum())
    if n == 0:
        return 0, math.nan, math.nan
    mae = point_metrics(beta[has], truth[has]).mae_deg
    inside = 0.0
    for gaussian in (True, False):  # scores.Prediction: Gaussian (nu None) or Student-t
        rows = has & (~np.isfinite(nu) if gaussian else np.isfinite(nu))
        if rows.any():
            pred = Prediction(beta[rows], variance[rows], None if gaussian else nu[rows])
            inside += coverage(pred, truth[rows], 0.9) * int(rows.sum())
    return n, mae, inside / n


def replay_drive(sensor, drive: Drive, options: ReadOptions) -> DriveResult:
    """Replay one drive into its CSV as ``uahl run SENSOR_DIR FILE`` does; never raises
    for the drive's own faults (a failed result with the one-line error instead)."""
    start = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DataWarning)
            result = _replay(sensor, drive, options)
        result.warnings[:0] = [str(w.message) for w in caught
                               if issubclass(w.category, DataWarning)]  # fmt: skip
    except Exception as exc:  # noqa: BLE001 — a drive's fault, whatever it is, is its own
        result = DriveResult(drive.name, drive.source, "failed", error=one_line(exc))
    result.seconds = time.perf_counter() - start
    result.worker = _worker_name()
    return result


def replay_to_csv(sensor, rec, labels: Sequence[str], out: str | os.PathLike):
    """Replay ``rec`` through ``sensor`` into the CSV ``out`` (atomically), one row per
    nominal tick with its flags (``labels`` flag every tick) and, where the recording has
    a reference β, ``beta_true_deg``: what ``uahl run`` writes for one file and for each
    drive of a folder. Returns the replay's summary and, with a reference, the arrays
    (β, variance, ν, reference) of every tick for :func:`drive_scores` (else None)."""
    from uahl.sensor.replay import ReplaySummary, replay
    from uahl.sensor.stream import ROW_COLUMNS
    from uahl.signals import DEG

    summary = ReplaySummary()
    target = rec.target if rec.has_target else None
    columns = [*ROW_COLUMNS, *(("beta_true_deg",) if target is not None else ())]
    ticks = replay(sensor, rec.time, rec.inputs, extra_faults=list(labels), summary=summary)
    beta, variance, nu, truth = [], [], [], []
    with atomic_path(out) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for est, row_index, names in ticks:
            row = est.row()
            row["flags"] = names
            if target is not None:
                true = math.nan if row_index is None else float(target[row_index])
                row["beta_true_deg"] = true / DEG
                beta.append(est.beta)
                variance.append(est.variance)
                nu.append(est.nu)
                truth.append(true)
            writer.writerow(csv_line(row))
    if target is None:
        return summary, None
    return summary, tuple(np.asarray(a, dtype=np.float64) for a in (beta, variance, nu, truth))


def _replay(sensor, drive: Drive, options: ReadOptions) -> DriveResult:
    from uahl.data.timing_checks import run_findings
    from uahl.data.validate import check_distribution
    from uahl.data.vehicle_logs import load_recording
    from uahl.signals import DEG

    path = Path(drive.source)
    read = {"channel_map": options.channel_map, "dbc": options.dbc, "gaps": options.gaps}
    if options.strict:
        rec = load_recording(path, **read, allow_target_nan=True)
        notes: list[str] = []
    else:
        rec = load_recording(path, **read, as_logged=True)
        notes = [f"note: {note}" for note in rec.notes]
    findings = check_distribution(rec.inputs, sensor.bundle.normalizer)
    timing = run_findings(rec.time, rec.inputs)  # lags between tied signals, the rate
    labels = [*(f.label for f in findings), *(label for label, _ in timing)]
    summary, scored = replay_to_csv(sensor, rec, labels, drive.out)
    result = DriveResult(
        drive.name, drive.source, "ok", rows=summary.ticks,
        duration_s=summary.ticks * sensor.dt, flagged=summary.flagged,
        flags=dict(summary.labels), restarts=len(summary.restarts),
        dropped=sum(summary.dropped.values()),
        warnings=[*notes, *(f"{f.message}; flagged {f.label}" for f in findings),
                  *(f"{message}; flagged {label}" for label, message in timing)],
    )  # fmt: skip
    if scored is not None:
        result.scored, result.mae_deg, result.coverage90 = drive_scores(*scored)
    if sensor.adaptation is not None:
        params = sensor.adaptation.params()
        result.adaptation = {"steering_offset_deg": params.steering_offset / DEG,
                             "steering_ratio": params.steering_ratio,
                             "stiffness_factor": sensor.adaptation.stiffness_factor}  # fmt: skip
    return result


# ----------------------------------------------------------------------------- workers
class _Cached:
    """A worker's sensor and whether a drive has run through it since it was built."""

    def __init__(self, sensor) -> None:
        self.sensor, self.used = sensor, False

    def fresh(self):
        """The sensor as loaded: reset (and a fresh adaptation from the sensor folder's
        state) once it has replayed a drive."""
        if self.used:
            sensor = self.sensor
            if sensor.adaptation is not None:
                from uahl.sensor.adaptation import adaptation_for

                sensor.adaptation = adaptation_for(sensor.bundle)  # as VirtualSensor(adapt=True)
            sensor.reset()
        self.used = True
        return self.sensor


_LOCAL = threading.local()


def worker_sensor(spec: SensorSpec, key: str = ""):
    """This thread's sensor for ``spec``, loaded on first use and kept, reset for the next
    drive. ``key`` tells sensor folders apart whose files changed under the same path
    (:func:`settings_fingerprint`): a long-lived Dask worker then loads the new one."""
    cache = getattr(_LOCAL, "sensors", None)
    if cache is None:
        cache = _LOCAL.sensors = {}
    if (spec, key) not in cache:
        cache.clear()  # one sensor per worker thread
        cache[spec, key] = _Cached(spec.build())
    return cache[spec, key].fresh()


def _drive_task(spec: SensorSpec, key: str, options: ReadOptions, drive: Drive) -> DriveResult:
    """One drive on a worker (pool process or Dask worker)."""
    try:
        sensor = worker_sensor(spec, key)
    except Exception as exc:  # noqa: BLE001 — the sensor cannot load on this worker
        return DriveResult(drive.name, drive.source, "failed", worker=_worker_name(),
                           error=f"the sensor did not load on this worker: {one_line(exc)}")
    return replay_drive(sensor, drive, options)


def _terminate(signum, frame):  # noqa: ANN001
    sys.exit(128 + signum)  # unwinds: the drive's temporary file is removed


def _init_pool_worker(spec: SensorSpec, key: str) -> None:
    """A pool process: Ctrl-C is the main process's to handle; SIGTERM unwinds; the
    sensor is loaded now, once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        worker_sensor(spec, key)
    except Exception:  # noqa: BLE001, S110 — reported per drive by _drive_task
        pass


# ----------------------------------------------------------------------------- engines
OnResult = Callable[[DriveResult], None]


def _serial(todo: Sequence[Drive], options, on_result: OnResult, sensor) -> None:
    cached = _Cached(sensor)
    for drive in todo:
        on_result(replay_drive(cached.fresh(), drive, options))


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _pool(todo: Sequence[Drive], spec, key, options, on_result: OnResult, workers: int) -> None:
    """A local process pool with at most ``workers`` drives in flight, so that a worker
    that dies (out of memory) is known by its drives: they fail, a new pool goes on."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(todo)[::-1]
    context = multiprocessing.get_context("spawn")  # no fork of a process holding torch
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                   initializer=_init_pool_worker, initargs=(spec, key))  # fmt: skip
        try:
            running: dict = {}
            broken = False
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    drive = queue.pop()
                    running[pool.submit(_drive_task, spec, key, options, drive)] = drive
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    drive = running.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        broken = True
                        result = DriveResult(drive.name, drive.source, "failed",
                                             error="the worker process died (out of memory?) "
                                                   "while replaying it")  # fmt: skip
                    except Exception as exc:  # noqa: BLE001 — e.g. a result that did not pickle
                        result = DriveResult(drive.name, drive.source, "failed",
                                             error=one_line(exc))
                    on_result(result)
            for drive in running.values():  # in flight when the pool broke
                on_result(DriveResult(drive.name, drive.source, "failed",
                                      error="the worker process died (out of memory?) "
                                            "while replaying it or a drive beside it"))  # fmt: skip
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)


def _stop_pool(pool) -> None:
    """Stop a pool now: its workers unwind (their temporary files go), queued work is
    dropped."""
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
    else:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            if process.is_alive():
                process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def dask_client(address: str):
    """A client of the Dask scheduler at ``address`` (``tcp://host:8786``), or a
    ConfigError naming what is missing."""
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ConfigError('--scheduler needs dask.distributed: pip install "uahl[fleet]"') from exc
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address}: {one_line(exc)}") from exc


def _dask(todo: Sequence[Drive], spec, key, options, on_result: OnResult, address: str) -> None:
    from dask.distributed import as_completed

    client = dask_client(address)
    try:
        token = hashlib.sha1(f"{time.time_ns()}{os.getpid()}".encode()).hexdigest()[:8]
        futures = {
            client.submit(_drive_task, spec, key, options, drive, pure=False,
                          key=f"uahl-run-{token}-{i}"): drive
            for i, drive in enumerate(todo)
        }  # fmt: skip
        try:
            for future in as_completed(futures):
                drive = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # noqa: BLE001 — a worker lost (KilledWorker) etc.
                    result = DriveResult(drive.name, drive.source, "failed",
                                         error=f"on the cluster: {one_line(exc)}")
                on_result(result)
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        client.close()


# ----------------------------------------------------------------------------- a fleet
@dataclass
class FleetRun:
    """A fleet run's drives and their results, in drive order."""

    out_dir: Path
    drives: list[Drive]
    results: list[DriveResult]

    @property
    def failed(self) -> list[DriveResult]:
        return [r for r in self.results if r.status == "failed"]

    @property
    def summary_path(self) -> Path:
        return self.out_dir / SUMMARY_NAME


def run_fleet(
    folder: str | os.PathLike,
    out_dir: str | os.PathLike,
    spec: SensorSpec,
    options: ReadOptions = ReadOptions(),  # noqa: B008 (a frozen dataclass)
    *,
    pattern: str | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    on_result: OnResult | None = None,
) -> FleetRun:
    """Replay every drive of ``folder`` into ``out_dir`` (see the module docstring).

    ``workers``: processes of the local pool (default: the cores; 1: this process);
    ``scheduler``: a Dask scheduler's address instead. ``on_result`` is called in this
    process after each drive's record and the summary are written. An interrupt stops
    the workers, leaves the summary of what is done (the rest ``pending``) and is raised
    on; ``resume=True`` then goes on from there.
    """
    from uahl.progress import progress_bar

    if scheduler is not None and workers is not None:
        raise ConfigError("--workers sizes the local pool; a Dask cluster has its own "
                          "workers (dask worker --nworkers)")  # fmt: skip
    out_dir = Path(out_dir)
    drives = find_drives(folder, out_dir, pattern)
    settings = settings_fingerprint(spec, options)
    prints = {d.name: _drive_fingerprint(settings, d) for d in drives}
    results: dict[str, DriveResult] = {}
    if resume:
        for drive in drives:
            done = _read_done(out_dir, drive, prints[drive.name])
            if done is not None:
                results[drive.name] = done
    todo = [d for d in drives if d.name not in results]
    # The sensor's own errors (a folder that does not load, an unknown fusion) once, here,
    # before anything is written; built here when it runs here.
    n_local = min(workers or default_workers(), len(todo))
    sensor = None
    if todo and scheduler is None and n_local <= 1:
        sensor = spec.build()
    elif todo:
        spec.check()

    def ordered() -> list[DriveResult]:
        return [results.get(d.name) or DriveResult(d.name, d.source, "pending") for d in drives]

    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(out_dir, drives)
    bar = progress_bar(total=len(drives), initial=len(results), desc="drives", unit="drive",
                       disable=not progress)  # fmt: skip

    def record(result: DriveResult) -> None:
        _write_record(out_dir, result, prints[result.drive])
        results[result.drive] = result
        write_summary(out_dir / SUMMARY_NAME, ordered())
        bar.update(1)
        failed = sum(r.status == "failed" for r in results.values())
        if failed:
            bar.set_postfix(failed=failed)
        if on_result is not None:
            on_result(result)

    try:
        write_summary(out_dir / SUMMARY_NAME, ordered())
        if not todo:
            pass
        elif scheduler is not None:
            _dask(todo, spec, settings, options, record, scheduler)
        elif n_local <= 1:
            _serial(todo, options, record, sensor)
        else:
            _pool(todo, spec, settings, options, record, n_local)
    finally:
        bar.close()
        write_summary(out_dir / SUMMARY_NAME, ordered())
    return FleetRun(out_dir, drives, ordered())
