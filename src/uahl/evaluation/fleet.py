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
import dataclasses
import hashlib
import json
import math
import os
import signal
import socket
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uahl.atomic import atomic_path, jsonable, write_text_atomic
from uahl.errors import ConfigError, DataError, DataWarning, UahlError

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


def _replay(sensor, drive: Drive, options: ReadOptions) -> DriveResult:
    from uahl.data.timing_checks import run_findings
    from uahl.data.validate import check_distribution
    from uahl.data.vehicle_logs import load_recording
    from uahl.sensor.replay import ReplaySummary, replay
    from uahl.sensor.stream import ROW_COLUMNS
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
    summary = ReplaySummary()
    target = rec.target if rec.has_target else None
    columns = [*ROW_COLUMNS, *(("beta_true_deg",) if target is not None else ())]
    labels = [*(f.label for f in findings), *(label for label, _ in timing)]
    ticks = replay(sensor, rec.time, rec.inputs, extra_faults=labels, summary=summary)
    beta, variance, nu, truth = [], [], [], []
    with atomic_path(drive.out) as tmp, open(tmp, "w", newline="") as fh:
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
    result = DriveResult(
        drive.name, drive.source, "ok", rows=summary.ticks,
        duration_s=summary.ticks * sensor.dt, flagged=summary.flagged,
        flags=dict(summary.labels), restarts=len(summary.restarts),
        dropped=sum(summary.dropped.values()),
        warnings=[*notes, *(f"{f.message}; flagged {f.label}" for f in findings),
                  *(f"{message}; flagged {label}" for label, message in timing)],
    )  # fmt: skip
    if target is not None:
        result.scored, result.mae_deg, result.coverage90 = drive_scores(
            *(np.asarray(a, dtype=np.float64) for a in (beta, variance, nu, truth)))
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


# ----------------------------------------------------------------------------- state
def _record_path(out_dir: Path, name: str) -> Path:
    return out_dir / STATE_DIR / f"{name}.json"


def _sensor_fingerprint(sensor_dir: str | os.PathLike) -> list:
    root = Path(sensor_dir)
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return [[p.relative_to(root).as_posix(), p.stat().st_size, p.stat().st_mtime_ns]
            for p in files]  # fmt: skip


def _file_fingerprint(path: str | os.PathLike | None):
    if path is None:
        return None
    p = Path(path)
    stat = p.stat()
    return [str(p.resolve()), stat.st_size, stat.st_mtime_ns]


def settings_fingerprint(spec: SensorSpec, options: ReadOptions) -> str:
    """What makes a drive's output what it is, besides the drive: the sensor folder's
    files, the sensor's and the reading's settings."""
    data = {
        "spec": dataclasses.asdict(spec) | {"sensor_dir": str(Path(spec.sensor_dir).resolve())},
        "sensor": _sensor_fingerprint(spec.sensor_dir),
        "options": dataclasses.asdict(options),
        "map": _file_fingerprint(options.channel_map),
        "dbc": _file_fingerprint(options.dbc),
    }
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _drive_fingerprint(settings: str, drive: Drive) -> str:
    return hashlib.sha256(json.dumps([settings, _file_fingerprint(drive.source)]).encode()
                          ).hexdigest()  # fmt: skip


def _read_done(out_dir: Path, drive: Drive, fingerprint: str) -> DriveResult | None:
    """The drive's earlier result, if it is done with these settings and its CSV is there."""
    path = _record_path(out_dir, drive.name)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if (record.get("format") != _RECORD_FORMAT or record.get("fingerprint") != fingerprint
            or not Path(drive.out).is_file()):  # fmt: skip
        return None
    result = DriveResult.from_dict(record.get("result", {}))
    if not result.ok:
        return None
    result.resumed = True
    return result


def _write_record(out_dir: Path, result: DriveResult, fingerprint: str) -> None:
    record = {"format": _RECORD_FORMAT, "fingerprint": fingerprint, "result": result.to_dict()}
    write_text_atomic(_record_path(out_dir, result.drive), json.dumps(record, indent=1) + "\n")


def _remove_leftovers(out_dir: Path, drives: Iterable[Drive]) -> None:
    """Temporary files a killed run left beside the outputs (never under the final names)."""
    for drive in drives:
        out = Path(drive.out)
        for tmp in out.parent.glob(f".{out.name}.*.tmp"):
            tmp.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- summary
SUMMARY_COLUMNS = ("drive", "file", "status", "error", "rows", "duration_s", "flagged",
                   "restarts", "dropped", "scored", "mae_deg", "coverage90", "seconds",
                   "worker", "resumed", "warnings")  # fmt: skip


def _cell(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else ""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    if isinstance(value, list):
        return " | ".join(value)
    return str(value)


def write_summary(path: str | os.PathLike, results: Sequence[DriveResult]) -> None:
    """``summary.csv``: one row per drive (the columns of :data:`SUMMARY_COLUMNS`, then
    ``flag_<kind>`` per flag kind seen, then the adapted parameters), atomically."""
    kinds = sorted({k for r in results for k in r.flags})
    adapted = sorted({k for r in results for k in r.adaptation})
    header = [*SUMMARY_COLUMNS, *(f"flag_{k}" for k in kinds), *(f"adapt_{k}" for k in adapted)]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for r in results:
            cells = [_cell(getattr(r, c)) for c in SUMMARY_COLUMNS]
            done = r.status == "ok"
            cells += [str(r.flags.get(k, 0)) if done else "" for k in kinds]
            cells += [_cell(float(r.adaptation[k])) if k in r.adaptation else "" for k in adapted]
            writer.writerow(cells)


def read_summary(path: str | os.PathLike) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def pooled(results: Sequence[DriveResult]) -> tuple[int, float, float]:
    """(ticks, MAE, coverage) over every scored tick of the drives: the per-drive values
    weighted by their ticks."""
    scored = [r for r in results if r.ok and r.scored]
    n = sum(r.scored for r in scored)
    if n == 0:
        return 0, math.nan, math.nan
    mae = sum(r.mae_deg * r.scored for r in scored) / n
    return n, mae, sum(r.coverage90 * r.scored for r in scored) / n


def _num(value: float, digits: int) -> str:
    return "–" if math.isnan(value) else f"{value:.{digits}f}"


def format_table(results: Sequence[DriveResult], limit: int = TABLE_ROWS) -> str:
    """The terminal's short table: failed drives first, then the others in order, at most
    ``limit`` rows, and a line over all drives."""
    shown = [r for r in results if not r.ok] + [r for r in results if r.ok]
    width = max([5, *(len(r.drive) for r in shown[:limit])])
    lines = [f"{'drive':<{width}}  {'status':<7} {'rows':>8} {'min':>7} {'flagged':>8}  "
             f"{'MAE °':>6} {'cov90':>5}  flags / error"]  # fmt: skip
    for r in shown[:limit]:
        if r.ok:
            share = f"{100.0 * r.flagged / r.rows:.1f} %" if r.rows else "–"
            top = sorted(r.flags.items(), key=lambda kv: (-kv[1], kv[0]))[:3]
            note = ", ".join(f"{k} {n}" for k, n in top) + (" (resumed)" if r.resumed else "")
            lines.append(f"{r.drive:<{width}}  {'ok':<7} {r.rows:>8} {r.duration_s / 60:>7.1f} "
                         f"{share:>8}  {_num(r.mae_deg, 3):>6} {_num(r.coverage90, 2):>5}  "
                         f"{note}")  # fmt: skip
        else:
            lines.append(f"{r.drive:<{width}}  {r.status:<7} {'':>8} {'':>7} {'':>8}  "
                         f"{'':>6} {'':>5}  {r.error}")  # fmt: skip
    if len(shown) > limit:
        lines.append(f"… {len(shown) - limit} more drives in {SUMMARY_NAME}")
    ok = [r for r in results if r.ok]
    n, mae, cov = pooled(results)
    hours = sum(r.duration_s for r in ok) / 3600.0
    resumed = sum(r.resumed for r in ok)
    failed = sum(r.status == "failed" for r in results)
    pending = sum(r.status == "pending" for r in results)
    line = (f"{len(results)} drives: {len(ok)} ok ({resumed} resumed), {failed} failed"
            + (f", {pending} not run" if pending else "")
            + f"; {hours:.2f} h of driving")  # fmt: skip
    if n:
        line += f"; over the {n} ticks with a reference β: MAE {mae:.3f}°, 90 % coverage {cov:.3f}"
    lines.append(line)
    return "\n".join(lines)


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
    options: ReadOptions = ReadOptions(),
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
