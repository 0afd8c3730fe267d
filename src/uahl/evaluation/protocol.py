"""The public benchmark's scoring protocol ``revsted-ssa-1`` (``uahl evaluate --protocol``).

The open benchmark sideslip_bench (MIT licence) scores sideslip estimators on the full
ReV-StED this way, and publishes the test predictions and scores of seven methods:

- **pieces**: the test part of the time-continuous split (:mod:`uahl.data.continuous`)
  of the data: on the real data the last 146 405 rows of recording 6 and all 41 261 of
  recording 7. The split is cut from the data itself, whatever split the sensor was
  fitted on (``split.json`` only decides whether a note says the pieces may hold
  training rows);
- **causal runs**: every estimator runs over each piece from its first sample, with no
  state carried from outside the piece. The streaming sensor is
  :class:`uahl.sensor.stream.VirtualSensor` from a cold start, one tick per stored row
  (its fallbacks, gap handling and all). The components, fusions and baselines are the
  batch estimates of :func:`uahl.sensor.bundle.batch_estimates` /
  :func:`~uahl.sensor.bundle.ml_estimates`, whose window ending at t uses rows ≤ t only.
  A model with a window of L samples has no output for the first L − 1 samples of a
  piece; there it takes **VMM-2's β** (which runs from the first sample), the value the
  streaming sensor itself gives while its window fills, so that every estimator has one
  value per sample (the number of such rows is reported);
- **scoring**: the first 20 samples of each piece are dropped; errors e = prediction −
  truth (Correvit β at the CoG, degrees, formed in float32) are pooled over the pieces;
  RMSE, MAE, P95 (95th percentile of |e|, ``numpy.percentile``'s linear interpolation)
  and MaxE in float64, gated (``speedo_obd`` ≥ 5 km/h, keys ending ``_g5``) and ungated,
  with n; MAE / P95 / MaxE per speedometer bin [0, 5), [5, 10), [10, 20), [20, 30),
  [30, 50), [50, ∞) km/h (the first bin also takes reversing, v < 0). The speedometer is
  restored to km/h from SI and rounded to 1e-6 km/h (the files carry at most four
  decimals), so that a stored 5.000 km/h is gated in. Samples whose truth is missing
  (NaN) are left out and counted;
- **prediction files** (``--export-predictions DIR``): one HDF5 file per test piece,
  named after its recording (``ReVSTED_recording_6.h5``, ``ReVSTED_recording_7.h5``),
  each holding one 1-D float32 dataset ``beta_deg`` with one value per sample of the
  piece (the 20 dropped ones included). The streaming sensor's files lie in DIR, each
  other estimator's in ``DIR/NAME/``. Written with h5py (``pip install "uahl[protocol]"``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uahl.atomic import atomic_path, write_text_atomic
from uahl.data.continuous import TIME_CONTINUOUS, Piece
from uahl.data.recording import Recording
from uahl.errors import ConfigError, DataError
from uahl.signals import DEG, I_SPEEDOMETER, KMH

PROTOCOL = "revsted-ssa-1"
PROTOCOLS = (PROTOCOL,)
WARMUP_SAMPLES = 20
GATE_KMH = 5.0
SPEED_BINS_KMH = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0, math.inf)
KMH_DECIMALS = 6
PREDICTION_DATASET = "beta_deg"
SENSOR_NAME = "UAHL sensor (streaming, {fusion})"

#: The benchmark's published test scores, gated; medians over 10 seeds. RMSE, MAE, P95,
#: MaxE in degrees (docs/evaluation.md, "The ReV-StED protocol").
PUBLISHED: dict[str, tuple[float, float, float, float]] = {
    "TCN": (0.270, 0.200, 0.531, 2.24),
    "GRU": (0.271, 0.198, 0.533, 2.31),
    "LSTM": (0.273, 0.200, 0.531, 2.57),
    "RNN": (0.276, 0.200, 0.523, 2.75),
    "TDNN": (0.278, 0.207, 0.544, 2.26),
    "EKF (single track + IMU biases)": (0.361, 0.262, 0.671, 5.60),
    "linear KF (single track)": (0.370, 0.251, 0.650, 4.69),
    "TCN + mirror symmetry": (0.255, 0.194, 0.506, 1.70),
    "RNN + mirror symmetry": (0.257, 0.193, 0.512, 1.86),
}
PUBLISHED_SOURCE = (
    "sideslip_bench (MIT licence), protocol revsted-ssa-1: the real ReV-StED's test part, "
    "gated (speedo_obd ≥ 5 km/h), medians over 10 seeds"
)
GATED_KEYS = ("rmse_g5", "mae_g5", "p95_g5", "maxe_g5")


# ------------------------------------------------------------------ metrics


def speed_bin_labels() -> list[str]:
    edges = SPEED_BINS_KMH
    return [f"{edges[k]:g}-{edges[k + 1]:g}" for k in range(len(edges) - 1)]


def _summary(abs_err: np.ndarray) -> tuple[float, float, float, float]:
    """(RMSE, MAE, P95, MaxE) of |e| in float64; NaN for no sample."""
    if abs_err.size == 0:
        return (math.nan,) * 4
    return (
        float(np.sqrt(np.mean(abs_err**2))),
        float(np.mean(abs_err)),
        float(np.percentile(abs_err, 95)),  # linear interpolation, the default
        float(np.max(abs_err)),
    )


def metrics(errors_deg: np.ndarray, speed_kmh: np.ndarray) -> dict[str, Any]:
    """The protocol's scores of pooled errors (deg) at speedometer readings (km/h)."""
    abs_err = np.abs(np.asarray(errors_deg).astype(np.float64))
    speed = np.asarray(speed_kmh, dtype=np.float64)
    if abs_err.shape != speed.shape:
        raise ValueError(f"{abs_err.size} errors but {speed.size} speeds")
    out: dict[str, Any] = {}
    for suffix, sel in (("_g5", speed >= GATE_KMH), ("", np.ones(speed.shape, dtype=bool))):
        rmse, mae, p95, maxe = _summary(abs_err[sel])
        out.update({f"rmse{suffix}": rmse, f"mae{suffix}": mae, f"p95{suffix}": p95,
                    f"maxe{suffix}": maxe, f"n{suffix}": int(sel.sum())})  # fmt: skip
    bins = {}
    edges = SPEED_BINS_KMH
    for k, label in enumerate(speed_bin_labels()):
        above = speed >= edges[k] if k > 0 else np.ones(speed.shape, dtype=bool)
        sel = above & (speed < edges[k + 1])
        _, mae, p95, maxe = _summary(abs_err[sel])
        bins[label] = {"n": int(sel.sum()), "mae": mae, "p95": p95, "maxe": maxe}
    out["speed_bins"] = bins
    return out


def speed_in_kmh(speed_si: np.ndarray) -> np.ndarray:
    """The speedometer back in file units, rounded so that stored values come back exact."""
    return np.round(np.asarray(speed_si, dtype=np.float64) / KMH, KMH_DECIMALS)


def pooled_errors(
    predictions_deg: Sequence[np.ndarray],
    truth_deg: Sequence[np.ndarray],
    speed_kmh: Sequence[np.ndarray],
    *,
    warmup: int = WARMUP_SAMPLES,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(errors in float32 deg, speeds km/h, samples left out for a missing truth) pooled
    over the pieces, the first ``warmup`` samples of each dropped."""
    errs, speeds, missing = [], [], 0
    for pred, truth, speed in zip(predictions_deg, truth_deg, speed_kmh, strict=True):
        pred = np.asarray(pred, dtype=np.float32)[warmup:]
        truth = np.asarray(truth, dtype=np.float32)[warmup:]
        if pred.shape != truth.shape:
            raise ValueError(f"{pred.size} predictions for {truth.size} samples")
        if not np.all(np.isfinite(pred)):
            raise ValueError("a prediction is not finite")
        ok = np.isfinite(truth)
        missing += int((~ok).sum())
        errs.append((pred - truth)[ok])  # float32 arithmetic, as the protocol
        speeds.append(np.asarray(speed, dtype=np.float64)[warmup:][ok])
    return np.concatenate(errs), np.concatenate(speeds), missing


# ------------------------------------------------------------------ the runs


@dataclass
class ProtocolRun:
    """Every estimator's β (deg, float32) on every test piece, and their scores."""

    pieces: list[Piece]
    truth_deg: list[np.ndarray]
    speed_kmh: list[np.ndarray]
    predictions: dict[str, list[np.ndarray]]
    sensor: str
    filled_rows: dict[str, int] = field(default_factory=dict)
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    missing_truth: int = 0
    notes: list[str] = field(default_factory=list)

    def score(self) -> None:
        for name, preds in self.predictions.items():
            err, speed, self.missing_truth = pooled_errors(preds, self.truth_deg,
                                                           self.speed_kmh)  # fmt: skip
            self.scores[name] = metrics(err, speed)

    def to_tables(self) -> dict[str, Any]:
        """``tables.json``'s ``protocol`` entry."""
        return {
            "name": PROTOCOL,
            "target": "Correvit β at the CoG, deg",
            "warmup_samples": WARMUP_SAMPLES,
            "gate": f"speedo_obd >= {GATE_KMH:g} km/h",
            "speed_bins_kmh": speed_bin_labels(),
            "pieces": [{"recording": p.recording, "first_row": p.start, "rows": p.rows}
                       for p in self.pieces],  # fmt: skip
            "sensor": self.sensor,
            "first_samples": "a model with a window of L samples gives VMM-2's β (the "
            "streaming sensor's fallback) for the first L-1 samples of each piece",
            "filled_rows": self.filled_rows,
            "missing_truth": self.missing_truth,
            "estimators": self.scores,
            "published": {n: dict(zip(GATED_KEYS, v, strict=True)) for n, v in PUBLISHED.items()},
            "published_source": PUBLISHED_SOURCE,
            "notes": self.notes,
        }


def protocol_pieces(path: str | Path) -> tuple[list[Piece], list[Recording]]:
    """The test pieces of the data's time-continuous split, each as a recording."""
    from uahl.data.continuous import load_in_index_order, pieces_of, split_time_continuous

    recordings = load_in_index_order(path)
    if any(not r.has_target for r in recordings):
        missing = next(r for r in recordings if not r.has_target)
        raise DataError("the protocol scores against β, which this recording lacks",
                        file=missing.source or missing.name)  # fmt: skip
    by_name = {r.name: r for r in recordings}
    pieces = [p for p in pieces_of(split_time_continuous(recordings)) if p.part == "test"]
    return pieces, [by_name[p.recording].slice(p.start, p.stop) for p in pieces]


def _filled(per_piece: list[np.ndarray], fallback: list[np.ndarray], window: int,
            name: str) -> tuple[list[np.ndarray], int]:  # fmt: skip
    """NaN before a full window → the fallback; any other NaN is a bug."""
    out, n = [], 0
    for beta, vm2 in zip(per_piece, fallback, strict=True):
        beta = np.array(beta, dtype=np.float64)
        gap = ~np.isfinite(beta)
        if gap[max(window - 1, 0):].any():
            raise AssertionError(f"{name}: no output at a sample with a full window")
        beta[gap] = vm2[gap]
        n += int(gap.sum())
        out.append(beta)
    return out, n


def batch_predictions(bundle, recs: list[Recording]) -> tuple[dict[str, list], dict[str, int]]:
    """Components, fusions and baselines on every piece (rad), first samples filled."""
    from uahl.evaluation.sensor_eval import BASELINE_ORDER
    from uahl.fusion.registry import by_kind
    from uahl.ml.registry import ml_display_name
    from uahl.sensor.bundle import batch_estimates, ml_estimates

    est = batch_estimates(bundle, recs)
    vm2 = [e["beta_vm2"] for e in est]
    L = bundle.window.encoder_length
    raw = {ml_display_name(bundle.ml_name): ([e["beta_ml"] for e in est], L),
           "VMM-1": ([e["beta_vm1"] for e in est], 1), "VMM-2": (vm2, 1)}  # fmt: skip
    for key, fusion in by_kind(bundle.fusions, "main").items():
        raw[fusion.display] = ([e[f"beta_{key}"] for e in est], L)
    for display in [*BASELINE_ORDER, *sorted(set(bundle.baselines) - set(BASELINE_ORDER))]:
        if display in bundle.baselines:
            base = bundle.baselines[display]
            out = ml_estimates(base.model, base.normalizer, recs)
            nan = [np.full(len(r), np.nan) for r in recs]
            raw[display] = ([o.get("beta", x) for o, x in zip(out, nan, strict=True)],
                            base.model.window.encoder_length)  # fmt: skip
    preds, filled = {}, {}
    for name, (per_piece, window) in raw.items():
        preds[name], filled[name] = _filled(per_piece, vm2, window, name)
    return preds, filled


def streaming_predictions(bundle, recs: list[Recording]) -> list[np.ndarray]:
    """The streaming sensor over each piece from a cold start, one tick per stored row."""
    import torch

    from uahl.sensor.stream import VirtualSensor

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one sample per call: threads only wait on each other
    try:
        sensor = VirtualSensor(bundle)
        out = []
        for rec in recs:
            sensor.reset()
            out.append(np.array([e.beta for e in sensor.run(rec.inputs, rec.time)]))
    finally:
        torch.set_num_threads(threads)
    return out


def run_protocol(
    bundle,
    data: str | Path,
    *,
    sensor_split=None,
    echo: Callable[[str], None] = print,
) -> ProtocolRun:
    """Every estimator of the sensor bundle scored by ``revsted-ssa-1`` on ``data``."""
    from uahl.data.continuous import pieces_of

    pieces, recs = protocol_pieces(data)
    echo(f"  protocol {PROTOCOL}: {len(pieces)} test piece(s), "
         + ", ".join(f"{p.recording} rows {p.start}…{p.stop - 1}" for p in pieces))  # fmt: skip
    notes = []
    if sensor_split is None or sensor_split.method != TIME_CONTINUOUS:
        notes.append("the sensor was not fitted on a time-continuous split: unless it was "
                     "fitted on other data, the test pieces may hold its training rows")
    elif [p for p in pieces_of(sensor_split) if p.part == "test"] != pieces:
        notes.append("the sensor's time-continuous split was cut on other data")
    preds_si, filled = batch_predictions(bundle, recs)
    echo(f"  streaming the sensor over {sum(len(r) for r in recs)} test rows ...")
    sensor_name = SENSOR_NAME.format(fusion=bundle.default_fusion)
    preds_si = {sensor_name: streaming_predictions(bundle, recs), **preds_si}
    run = ProtocolRun(
        pieces=pieces,
        truth_deg=[(r.target / DEG).astype(np.float32) for r in recs],
        speed_kmh=[speed_in_kmh(r.inputs[:, I_SPEEDOMETER]) for r in recs],
        predictions={n: [(b / DEG).astype(np.float32) for b in v] for n, v in preds_si.items()},
        sensor=sensor_name,
        filled_rows={n: v for n, v in filled.items() if v},
        notes=notes,
    )
    run.score()
    return run


# ------------------------------------------------------------------ prediction files


def folder_name(estimator: str) -> str:
    """A file-system name for an estimator: ``ML (Informer*)`` → ``ML_Informer``."""
    return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9.+-]", "_", estimator)).strip("_")


def write_prediction_file(path: str | Path, beta_deg: np.ndarray, **attrs: Any) -> Path:
    """One HDF5 file: the 1-D float32 dataset ``beta_deg`` (and descriptive attributes)."""
    try:
        import h5py
    except ImportError:
        raise ConfigError('writing prediction files needs h5py: pip install "uahl[protocol]"'
                          ) from None  # fmt: skip
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset(PREDICTION_DATASET, data=np.asarray(beta_deg, dtype=np.float32).ravel())
        for key, value in attrs.items():
            f.attrs[key] = value
    return path


def export_predictions(run: ProtocolRun, out_dir: str | Path) -> list[Path]:
    """The sensor's files in ``out_dir``, every other estimator's in ``out_dir/NAME/``."""
    out_dir = Path(out_dir)
    names = [p.recording for p in run.pieces]
    if len(set(names)) != len(names):
        raise DataError(f"two test pieces of one recording: {names}")
    written = []
    for estimator, preds in run.predictions.items():
        folder = out_dir if estimator == run.sensor else out_dir / folder_name(estimator)
        for piece, beta in zip(run.pieces, preds, strict=True):
            written.append(write_prediction_file(
                folder / f"{piece.recording}.h5", beta, protocol=PROTOCOL, estimator=estimator,
                recording=piece.recording, first_row=piece.start, rows=piece.rows))  # fmt: skip
    return written


# ------------------------------------------------------------------ the report


def _num(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def markdown(run: ProtocolRun, data: str) -> str:
    """The report's protocol section: our scores beside the published ones."""
    pieces = "; ".join(f"{p.recording} rows {p.start}–{p.stop - 1} ({p.rows})"
                       for p in run.pieces)  # fmt: skip
    out = [f"## Protocol {PROTOCOL} (the public benchmark's scoring)", "",
           f"Data: {data}. Test pieces of the time-continuous split: {pieces}. Every "
           "estimator runs causally over each piece from its first sample (the streaming "
           "sensor from a cold start); models with a window of L samples give VMM-2's β for "
           "the first L − 1 samples (the streaming sensor's fallback). The first "
           f"{WARMUP_SAMPLES} samples of each piece are dropped, errors (prediction − "
           "Correvit β, deg) pooled; g5: speedo_obd ≥ 5 km/h. Published rows: "
           f"{PUBLISHED_SOURCE}; they compare with ours only when the data are the real "
           "ReV-StED.", ""]  # fmt: skip
    head = ["estimator", "RMSE g5", "MAE g5", "P95 g5", "MaxE g5", "n g5",
            "RMSE", "MAE", "P95", "MaxE", "n"]  # fmt: skip
    rows = []
    for name, s in run.scores.items():
        rows.append([name, *(_num(s[k]) for k in GATED_KEYS), str(s["n_g5"]),
                     *(_num(s[k]) for k in ("rmse", "mae", "p95", "maxe")), str(s["n"])])
    for name, values in PUBLISHED.items():
        rows.append([f"{name} (published)", *(_num(v, 3) for v in values),
                     *["–"] * 6])  # fmt: skip
    out += [_table(head, rows), ""]
    labels = speed_bin_labels()
    out += ["MAE / P95 / MaxE (deg) per speedometer bin (km/h), ungated:", ""]
    bin_rows = [[name, *(f"{_num(s['speed_bins'][b]['mae'])} / {_num(s['speed_bins'][b]['p95'])}"
                         f" / {_num(s['speed_bins'][b]['maxe'])}" for b in labels)]
                for name, s in run.scores.items()]  # fmt: skip
    first = next(iter(run.scores.values()))
    out += [_table(["estimator", *labels], bin_rows),
            "", "Samples per bin: " + ", ".join(
                f"{b} {first['speed_bins'][b]['n']}" for b in labels) + "."]  # fmt: skip
    if run.filled_rows:
        out += ["", "Rows given VMM-2's β before the first full window: " + ", ".join(
            f"{n} {k}" for n, k in run.filled_rows.items()) + "."]  # fmt: skip
    for note in run.notes:
        out += ["", f"Note: {note}."]
    return "\n".join(out) + "\n"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def add_to_report(report_dir: str | Path, section: str) -> Path:
    """Put the section into ``report.md`` before its figures (at the end without them)."""
    path = Path(report_dir) / "report.md"
    text = path.read_text() if path.is_file() else ""
    marker = "\n## Figures\n"
    text = (text.replace(marker, f"\n{section}{marker}", 1) if marker in text
            else text + "\n" + section)  # fmt: skip
    write_text_atomic(path, text)
    return path


def format_scores(run: ProtocolRun) -> str:
    """The CLI's summary: gated and ungated scores per estimator, the published below."""
    lines = [f"Protocol {PROTOCOL} (test pieces, first {WARMUP_SAMPLES} samples dropped; deg)",
             f"  {'estimator':<34}{'RMSE_g5':>9}{'MAE_g5':>9}{'P95_g5':>9}{'MaxE_g5':>9}"
             f"{'RMSE':>9}{'MaxE':>9}"]  # fmt: skip
    for name, s in run.scores.items():
        lines.append(f"  {name:<34}" + "".join(f"{_num(s[k]):>9}" for k in (
            *GATED_KEYS, "rmse", "maxe")))  # fmt: skip
    for name, v in PUBLISHED.items():
        lines.append(f"  {name + ' (published)':<34}" + "".join(f"{x:>9.3f}" for x in v))
    return "\n".join(lines)


# ------------------------------------------------------------------ the command


def evaluate_with_protocol(
    sensor_dir: str | Path,
    data: str | Path,
    report_dir: str | Path,
    *,
    protocol: str = PROTOCOL,
    export_dir: str | Path | None = None,
    scenarios: str = "test",
    stride: int = 1,
    echo: Callable[[str], None] = print,
):
    """``uahl evaluate --protocol``: the usual report plus the protocol's scores (in
    ``tables.json`` under ``protocol`` and a report section) and optionally the files."""
    from uahl.data.splits import read_split
    from uahl.evaluation.run import run_evaluation
    from uahl.sensor import load

    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
    split_path = Path(sensor_dir) / "split.json"
    split = read_split(split_path) if split_path.is_file() else None
    run = run_protocol(load(sensor_dir), data, sensor_split=split, echo=echo)
    ev = run_evaluation(sensor_dir, data, report_dir, scenarios=scenarios, stride=stride,
                        echo=echo, extra_context={"protocol": run.to_tables()},
                        progress=False)  # fmt: skip
    add_to_report(report_dir, markdown(run, str(data)))
    if export_dir is not None:
        files = export_predictions(run, export_dir)
        echo(f"  wrote {len(files)} prediction file(s) under {export_dir}")
    return ev, run

