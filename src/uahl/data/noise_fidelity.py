"""Noise fidelity: the noise of a recording's signals, measured so that two files compare.

A simulator is only as faithful as its noise: the reference β's noise sets the floor of
every Table 1 MAE, and the onboard signals' noise and quantisation what an estimator must
see through. This module measures both on any recording in the ReV-StED schema (the real
sample, the full dataset, a user's own car, or a simulated benchmark) and puts a real
recording against a simulated one, with the bounds the simulator's defaults are held to.

Every figure is taken over the rows whose speedometer lies in ``speed_band_kmh`` (the
real sample's 11–37 km/h by default), in contiguous stretches of such rows:

- **white level**: the robust σ of the second difference over √6 (``MAD · 1.4826 / √6``).
  For white noise of σ the second difference has variance 6σ²; a smooth signal's second
  difference is near zero at 50 Hz, so this reads the noise, not the motion. The robust σ
  ignores the few rows where a maneuver's second difference is large.
- **quantisation step**: the smallest non-zero change between consecutive rows.
- **the steering on straight stretches**: over a maneuver the wheel's second difference
  reads the driver's hand crossing the ≈ 0.5° steps, not the sensor; on stretches of at
  least a second whose yaw rate stays within one CAN step of zero it reads the noise.
- **the reference's colour** (read as the lateral velocity ``v_y = v tan β``, ``v`` the
  speedometer, which for an optical sensor does not depend on the speed): Welch PSD
  (``nperseg`` 128 rows, each segment linearly detrended, stretches of at least 128
  rows, weighted by their length) averaged over 3–8, 8–15 and 15–25 Hz, in dB of
  (m/s)²/Hz; and the autocorrelation of the second difference at lags 1–3 (white noise:
  −0.67, 0.17, 0).

scipy's Welch estimator does the spectral work; only the band bookkeeping is here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import welch

from uahl import signals
from uahl.data.recording import EXACT_BETA, Recording

SPEED_BAND_KMH: tuple[float, float] = (11.0, 37.0)
"""The real sample's speed band: its rows lie between 11 and 37 km/h."""
PSD_BANDS_HZ: tuple[tuple[float, float], ...] = ((3.0, 8.0), (8.0, 15.0), (15.0, 25.0))
WELCH_NPERSEG = 128
AUTOCORR_LAGS = (1, 2, 3)
MAD_TO_SIGMA = 1.4826

#: Onboard signals of the table, in Eq. 15 order: the file's units are what a user reads.
SIGNAL_KEYS: tuple[str, ...] = tuple(c.key for c in signals.INPUT_CHANNELS)
STRAIGHT_STEERING = "steering_wheel_angle, straight"
"""The steering measured on straight stretches only (see :func:`measure_noise`)."""
STRAIGHT_YAW_RATE_DEG_S = 1.3
STRAIGHT_MIN_ROWS = 50


@dataclass(frozen=True)
class ReferenceNoise:
    """The colour of a lateral-velocity series, m/s."""

    white: float
    band_db: tuple[float, ...]
    """Mean PSD over :data:`PSD_BANDS_HZ`, dB re (m/s)²/Hz."""
    autocorr: tuple[float, ...]
    """Autocorrelation of the second difference at :data:`AUTOCORR_LAGS`."""


@dataclass(frozen=True)
class SignalNoise:
    """One onboard signal's quantisation step and white level, in the file's unit."""

    key: str
    unit: str
    step: float
    white: float


@dataclass(frozen=True)
class NoiseProfile:
    """Everything measured on one set of recordings."""

    rows: int
    """Rows inside the speed band."""
    reference: ReferenceNoise | None
    """The reference β read as ``v tan β``; None without a target."""
    exact: ReferenceNoise | None
    """The same for the simulator's exact β (``sim_beta``), where present: the motion
    content the truth itself carries."""
    reference_error: ReferenceNoise | None
    """The reference minus the exact β: the reference sensor's own error."""
    signals: dict[str, SignalNoise]


def band_stretches(speed_kmh: np.ndarray, band: tuple[float, float]) -> list[tuple[int, int]]:
    """Half-open row ranges of consecutive rows whose speed lies inside ``band``."""
    inside = np.isfinite(speed_kmh) & (speed_kmh >= band[0]) & (speed_kmh <= band[1])
    edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _second_differences(series: list[np.ndarray]) -> np.ndarray:
    parts = [np.diff(s, 2) for s in series if len(s) > 2]
    return np.concatenate(parts) if parts else np.empty(0)


def white_level(series: list[np.ndarray]) -> float:
    """Robust σ of the second difference over √6 (NaN with fewer than 3 rows)."""
    d2 = _second_differences(series)
    d2 = d2[np.isfinite(d2)]
    if d2.size == 0:
        return float("nan")
    return float(MAD_TO_SIGMA * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def smallest_step(series: list[np.ndarray], floor: float = 1e-6) -> float:
    """The smallest change between consecutive rows above ``floor`` (NaN if none)."""
    steps = [np.abs(np.diff(s)) for s in series if len(s) > 1]
    d = np.concatenate(steps) if steps else np.empty(0)
    d = d[np.isfinite(d) & (d > floor)]
    return float(d.min()) if d.size else float("nan")


def second_difference_autocorr(series: list[np.ndarray]) -> tuple[float, ...]:
    """Autocorrelation of the second difference at :data:`AUTOCORR_LAGS`, per stretch
    pooled (no lag crosses a stretch's end)."""
    d2s = [np.diff(s, 2) for s in series if len(s) > 2 + max(AUTOCORR_LAGS)]
    if not d2s:
        return tuple(float("nan") for _ in AUTOCORR_LAGS)
    centred = [d - np.mean(np.concatenate(d2s)) for d in d2s]
    var = float(sum(np.sum(d * d) for d in centred))
    out = []
    for lag in AUTOCORR_LAGS:
        cov = float(sum(np.sum(d[:-lag] * d[lag:]) for d in centred))
        out.append(cov / var if var > 0 else float("nan"))
    return tuple(out)


def band_psd_db(series: list[np.ndarray], rate_hz: float) -> tuple[float, ...]:
    """Welch PSD averaged over each of :data:`PSD_BANDS_HZ`, dB (NaN without a stretch of
    :data:`WELCH_NPERSEG` rows)."""
    spectra, weights = [], []
    for s in series:
        if len(s) >= WELCH_NPERSEG and np.all(np.isfinite(s)):
            freq, p = welch(s, fs=rate_hz, nperseg=WELCH_NPERSEG, detrend="linear")
            spectra.append(p)
            weights.append(len(s))
    if not spectra:
        return tuple(float("nan") for _ in PSD_BANDS_HZ)
    psd = np.average(np.array(spectra), axis=0, weights=weights)
    return tuple(float(10.0 * np.log10(psd[(freq >= lo) & (freq <= hi)].mean()))
                 for lo, hi in PSD_BANDS_HZ)


def reference_noise(series: list[np.ndarray], rate_hz: float) -> ReferenceNoise:
    return ReferenceNoise(white=white_level(series), band_db=band_psd_db(series, rate_hz),
                          autocorr=second_difference_autocorr(series))


def _in_file_units(recording: Recording, key: str) -> np.ndarray:
    channel = signals.channel(key)
    return recording.inputs[:, signals.IDX[key]] / abs(channel.to_si)


def _signal_noise(key: str, pieces: list[np.ndarray]) -> SignalNoise:
    unit = signals.channel(key).file_unit.split(" (")[0]
    return SignalNoise(key=key, unit=unit, step=smallest_step(pieces),
                       white=white_level(pieces))


def _straight_stretches(recordings: Sequence[Recording], speed_band_kmh: tuple[float, float]
                        ) -> list[tuple[Recording, int, int]]:
    """Stretches of at least :data:`STRAIGHT_MIN_ROWS` rows in the speed band whose yaw
    rate stays within one CAN step of zero (|ψ̇| ≤ 1.3 °/s): there the steering wheel is
    still and its second difference reads its noise rather than the driver's hand."""
    out = []
    for rec in recordings:
        speed = _in_file_units(rec, "speedometer")
        still = np.abs(_in_file_units(rec, "yaw_rate")) <= STRAIGHT_YAW_RATE_DEG_S
        for a, b in band_stretches(np.where(still, speed, np.nan), speed_band_kmh):
            if b - a >= STRAIGHT_MIN_ROWS:
                out.append((rec, a, b))
    return out


def _lateral_velocity(recording: Recording, beta: np.ndarray) -> np.ndarray:
    """``v tan β`` with ``v`` the speedometer, m/s."""
    return recording.inputs[:, signals.I_SPEEDOMETER] * np.tan(beta)


def measure_noise(recordings: Sequence[Recording], *,
                  speed_band_kmh: tuple[float, float] = SPEED_BAND_KMH) -> NoiseProfile:
    """The :class:`NoiseProfile` of ``recordings`` pooled (all at one rate)."""
    if not recordings:
        raise ValueError("measure_noise needs at least one recording")
    rate = recordings[0].sample_rate
    cuts = []
    for rec in recordings:
        speed_kmh = _in_file_units(rec, "speedometer")
        cuts.append([(rec, a, b) for a, b in band_stretches(speed_kmh, speed_band_kmh)])
    stretches = [c for per in cuts for c in per]

    def pieces(values_of) -> list[np.ndarray]:
        return [values_of(rec)[a:b] for rec, a, b in stretches]

    sig = {key: _signal_noise(key, pieces(lambda r, k=key: _in_file_units(r, k)))
           for key in SIGNAL_KEYS}
    straight = [(rec, a, b) for rec, a, b in _straight_stretches(recordings, speed_band_kmh)]
    sig[STRAIGHT_STEERING] = _signal_noise(
        "steering_wheel_angle",
        [_in_file_units(rec, "steering_wheel_angle")[a:b] for rec, a, b in straight])
    with_target = all(rec.target is not None for rec in recordings)
    with_exact = with_target and all(EXACT_BETA in rec.extra for rec in recordings)
    reference = exact = error = None
    if with_target:
        reference = reference_noise(pieces(lambda r: _lateral_velocity(r, r.target)), rate)
    if with_exact:
        exact = reference_noise(
            pieces(lambda r: _lateral_velocity(r, r.extra[EXACT_BETA])), rate)
        error = reference_noise(pieces(
            lambda r: _lateral_velocity(r, r.target) - _lateral_velocity(r, r.extra[EXACT_BETA])
        ), rate)
    return NoiseProfile(rows=sum(b - a for _, a, b in stretches), reference=reference,
                        exact=exact, reference_error=error, signals=sig)


# -- real against simulated ---------------------------------------------------------------

@dataclass(frozen=True)
class FidelityRow:
    """One line of the fidelity table: a quantity, real, simulated and their comparison."""

    quantity: str
    unit: str
    real: float
    sim: float
    comparison: str
    """"ratio" (sim / real), "dB" (sim − real, dB) or "diff" (sim − real)."""
    bounds: tuple[float, float] | None
    """The bound the simulator's defaults are held to, or None where only reported."""

    @property
    def value(self) -> float:
        if self.comparison in ("dB", "diff"):
            return self.sim - self.real
        if self.real == 0.0 and self.sim == 0.0:
            return 1.0  # both below what the measure resolves: alike
        return self.sim / self.real if self.real else float("nan")

    @property
    def within(self) -> bool | None:
        if self.bounds is None:
            return None
        return bool(np.isfinite(self.value) and self.bounds[0] <= self.value <= self.bounds[1])


#: The bounds the defaults are held to (sim against the real sample): the reference's
#: white level and colour, the brake pressure's step and the rear wheels' white level.
REFERENCE_WHITE_BOUNDS = (0.7, 1.4)
PSD_BAND_BOUNDS_DB = (-3.0, 3.0)
BRAKE_STEP_BOUNDS = (0.8, 1.25)
REAR_WHEEL_WHITE_BOUNDS = (0.6, 1.6)
_BOUNDED_SIGNALS = {
    ("brake_pressure", "step"): BRAKE_STEP_BOUNDS,
    ("wheel_speed_rl", "white"): REAR_WHEEL_WHITE_BOUNDS,
    ("wheel_speed_rr", "white"): REAR_WHEEL_WHITE_BOUNDS,
}


def _reference_rows(real: ReferenceNoise, sim: ReferenceNoise) -> list[FidelityRow]:
    rows = [FidelityRow("reference v_y: white level", "m/s", real.white, sim.white, "ratio",
                        REFERENCE_WHITE_BOUNDS)]
    for (lo, hi), r, s in zip(PSD_BANDS_HZ, real.band_db, sim.band_db, strict=True):
        rows.append(FidelityRow(f"reference v_y: PSD {lo:g}-{hi:g} Hz", "dB", r, s, "dB",
                                PSD_BAND_BOUNDS_DB))
    for lag, r, s in zip(AUTOCORR_LAGS, real.autocorr, sim.autocorr, strict=True):
        rows.append(FidelityRow(f"reference v_y: 2nd-difference autocorrelation, lag {lag}",
                                "", r, s, "diff", None))
    return rows


def fidelity_rows(real: NoiseProfile, sim: NoiseProfile) -> list[FidelityRow]:
    """The table: the reference's colour, then every signal's step and white level."""
    rows: list[FidelityRow] = []
    if real.reference is not None and sim.reference is not None:
        rows += _reference_rows(real.reference, sim.reference)
    for key in (*SIGNAL_KEYS, STRAIGHT_STEERING):
        r, s = real.signals[key], sim.signals[key]
        for what in ("step", "white"):
            label = "quantisation step" if what == "step" else "white level"
            rows.append(FidelityRow(f"{key}: {label}", r.unit, getattr(r, what),
                                    getattr(s, what), "ratio",
                                    _BOUNDED_SIGNALS.get((key, what))))
    return rows


def format_fidelity(rows: Sequence[FidelityRow]) -> str:
    """The table as aligned text."""
    lines = [f"{'quantity':<56} {'unit':>5} {'real':>9} {'sim':>9} {'sim vs real':>12} "
             f"{'bound':>14}  ok"]
    for row in rows:
        if row.comparison == "dB":
            comp = f"{row.value:+.1f} dB"
        elif row.comparison == "diff":
            comp = f"{row.value:+.2f}"
        else:
            comp = f"{row.value:.2f} x"
        bound = "" if row.bounds is None else (
            f"{row.bounds[0]:+g}..{row.bounds[1]:+g} dB" if row.unit == "dB"
            else f"{row.bounds[0]:g}..{row.bounds[1]:g} x")
        ok = {None: "", True: "yes", False: "NO"}[row.within]
        lines.append(f"{row.quantity:<56} {row.unit:>5} {_num(row.real):>9} "
                     f"{_num(row.sim):>9} {comp:>12} {bound:>14}  {ok}")
    return "\n".join(lines)


def _num(x: float) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x:.4g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.3e}"


def profile_lines(name: str, profile: NoiseProfile) -> list[str]:
    """The reference's decomposition where the exact β is known: total, the motion the
    truth carries, and the sensor's own error."""
    out = []
    for label, ref in (("reference", profile.reference), ("exact β", profile.exact),
                       ("reference − exact β", profile.reference_error)):
        if ref is None:
            continue
        bands = ", ".join(f"{lo:g}-{hi:g} Hz {db:.1f} dB"
                          for (lo, hi), db in zip(PSD_BANDS_HZ, ref.band_db, strict=True))
        out.append(f"{name} {label}: white {ref.white:.4f} m/s; {bands}; 2nd-difference "
                   f"autocorrelation {', '.join(f'{a:.2f}' for a in ref.autocorr)}")
    return out


def reference_floor(recordings: Sequence[Recording], *, min_speed_kmh: float = 5.0
                    ) -> float | None:
    """Mean |reference − exact β| in degrees over the rows at or above ``min_speed_kmh``
    (the evaluation's speed floor), or None where the exact β is not known."""
    if not recordings or not all(rec.target is not None and EXACT_BETA in rec.extra
                                 for rec in recordings):
        return None
    err = np.concatenate([rec.target - rec.extra[EXACT_BETA] for rec in recordings])
    speed = np.concatenate([_in_file_units(rec, "speedometer") for rec in recordings])
    keep = np.isfinite(err) & (speed >= min_speed_kmh)
    return float(np.rad2deg(np.mean(np.abs(err[keep])))) if keep.any() else None


def fidelity_json(rows: Sequence[FidelityRow], real: NoiseProfile, sim: NoiseProfile,
                  floor: float | None) -> dict:
    """The table and both profiles as plain data (for ``--json``)."""
    from dataclasses import asdict

    return {
        "rows": [{**asdict(r), "value": r.value, "within": r.within} for r in rows],
        "real": asdict(real),
        "sim": asdict(sim),
        "reference_floor_deg": floor,
        "speed_band_kmh": list(SPEED_BAND_KMH),
    }
