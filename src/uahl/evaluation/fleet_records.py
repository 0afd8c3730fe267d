"""A fleet run's state on disk, for resuming (the per-drive records and fingerprints), and
its summary (``summary.csv`` and the terminal table) (:mod:`uahl.evaluation.fleet`)."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from uahl.atomic import atomic_path, write_text_atomic
from uahl.evaluation.fleet_settings import (
    _RECORD_FORMAT,
    STATE_DIR,
    SUMMARY_NAME,
    TABLE_ROWS,
    Drive,
    DriveResult,
    ReadOptions,
    SensorSpec,
)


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
