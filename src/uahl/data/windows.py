"""Training windows for the sequence models.

See docs/conventions.md, "Signals and conventions" and "Splits".

Convention, with encoder length L, decoder context B (< L) and forecast F, for a window
starting at row ``s`` of a scenario (t = 1 ... L are rows s ... s+L-1, so t = L is row
``s+L-1``):

* ``x_enc`` = inputs of rows ``s ... s+L-1``, shape (L, 9);
* ``x_dec`` = inputs of rows ``s+L-1-B ... s+L-1+F`` (x_{L-B} ... x_{L+F}, B+F+1 tokens),
  the last F rows (the future, t > L) set to exactly zero after normalisation;
* ``y``     = β of rows ``s+L-1 ... s+L-1+F`` (t = L ... L+F), SI rad, not normalised.

A window needs L+F rows inside one scenario and never crosses a scenario boundary. The
inputs (normalised, float32) of all selected scenarios are concatenated once into one
``(N, 9)`` array; a window is only its start index into it (no copies). β is stored in a
separate array and is never part of any input tensor.

Normalisation statistics (:class:`Normalizer`) are fitted on the training scenarios' rows
only and saved as JSON beside the model.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from torch.utils.data import Dataset

from uahl import signals
from uahl.atomic import read_json, write_text_atomic
from uahl.data.recording import Recording, same_rate
from uahl.data.window_rows import Segment, scenario_segments, window_rows
from uahl.errors import ConfigError, DataError

NORMALIZER_FORMAT = "uahl-normalizer/1"
MIN_STD = 1e-6
"""A channel with a smaller standard deviation (e.g. a brake never pressed in the training
data) is scaled by 1 instead, so that it stays finite."""


def _check_common_rate(
    recordings: Sequence[Recording], expected_rate_hz: float | None = None
) -> None:
    """Windows count samples, so L = 100 is 2 s only at 50 Hz: refuse mixed rates, and a
    rate other than ``expected_rate_hz`` (the model's) when that is given."""
    rates = [(r.sample_rate, r) for r in recordings if len(r) > 1]
    if not rates:
        return
    reference = rates[0][0] if expected_rate_hz is None else expected_rate_hz
    for rate, rec in rates:
        if not same_rate(rate, reference):
            whose = (
                f"the {reference:.4g} Hz of {rates[0][1].name!r}"
                if expected_rate_hz is None
                else f"the model's {reference:.4g} Hz"
            )
            raise DataError(
                f"sample rate {rate:.4g} Hz differs from {whose}: a window of a fixed number "
                f"of samples would span different times; resample the recordings to one "
                f"rate (uahl.data.resample)",
                file=rec.source or rec.name,
                column="time",
            )


@dataclass
class Normalizer:
    """Per-channel mean and standard deviation of the 9 inputs and of the target (SI)."""

    input_mean: np.ndarray
    input_std: np.ndarray
    target_mean: float
    target_std: float
    n_samples: int = 0

    def __post_init__(self) -> None:
        self.input_mean = np.asarray(self.input_mean, dtype=np.float64).reshape(signals.N_INPUTS)
        self.input_std = np.asarray(self.input_std, dtype=np.float64).reshape(signals.N_INPUTS)
        values = [*self.input_mean, *self.input_std, self.target_mean, self.target_std]
        if not all(math.isfinite(v) for v in values):
            raise DataError("Normalizer statistics must be finite")
        if np.any(self.input_std <= 0) or self.target_std <= 0:
            raise DataError("Normalizer standard deviations must be positive")

    @classmethod
    def fit(
        cls, recordings: Sequence[Recording], scenario_ids: Collection[str] | None = None
    ) -> Normalizer:
        """Statistics over all rows of the given (training) scenarios; None = all."""
        segments = scenario_segments(recordings, scenario_ids)
        if not segments:
            raise DataError("no scenarios to fit the normalisation statistics on")
        count = 0
        s1 = np.zeros(signals.N_INPUTS)
        t_values = []
        for i, a, b, _ in segments:
            count += b - a
            s1 += recordings[i].inputs[a:b].sum(axis=0)
            if recordings[i].target is not None:
                t_values.append(recordings[i].target[a:b])
        mean = s1 / count
        # Second pass for the variance (numerically safer than sum of squares).
        s2 = np.zeros(signals.N_INPUTS)
        for i, a, b, _ in segments:
            s2 += ((recordings[i].inputs[a:b] - mean) ** 2).sum(axis=0)
        std = np.sqrt(s2 / count)
        std = np.where(std < MIN_STD, 1.0, std)
        if not t_values:
            raise DataError("no target (β) in the training scenarios to fit statistics on")
        t = np.concatenate(t_values)
        t = t[~np.isnan(t)]  # reference dropouts kept as NaN (read_recording option)
        if t.size == 0:
            raise DataError("the training scenarios' target (β) is NaN throughout")
        t_std = float(np.std(t))
        return cls(
            input_mean=mean,
            input_std=std,
            target_mean=float(np.mean(t)),
            target_std=t_std if t_std >= MIN_STD else 1.0,
            n_samples=count,
        )

    def transform_inputs(self, x: np.ndarray) -> np.ndarray:
        """(x - mean) / std over the last axis (one sample ``(9,)`` or a batch ``(..., 9)``)."""
        return (np.asarray(x) - self.input_mean) / self.input_std

    def inverse_inputs(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z) * self.input_std + self.input_mean

    def transform_target(self, y: np.ndarray) -> np.ndarray:
        return (np.asarray(y) - self.target_mean) / self.target_std

    def inverse_target(self, z: np.ndarray) -> np.ndarray:
        """Normalised target back to rad (for a model that predicts a normalised β)."""
        return np.asarray(z) * self.target_std + self.target_mean

    def to_dict(self) -> dict:
        return {
            "format": NORMALIZER_FORMAT,
            "channels": list(signals.INPUT_KEYS),
            "target": signals.TARGET.key,
            "input_mean": [float(v) for v in self.input_mean],
            "input_std": [float(v) for v in self.input_std],
            "target_mean": self.target_mean,
            "target_std": self.target_std,
            "n_samples": self.n_samples,
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "<dict>") -> Normalizer:
        if data.get("format") != NORMALIZER_FORMAT:
            raise DataError(
                f"not a normaliser file (format {data.get('format')!r}, expected "
                f"{NORMALIZER_FORMAT!r})",
                file=source,
            )
        if list(data.get("channels", [])) != list(signals.INPUT_KEYS):
            raise DataError(
                f"normaliser channels {data.get('channels')} differ from the package's "
                f"{list(signals.INPUT_KEYS)}",
                file=source,
            )
        try:
            return cls(
                input_mean=np.array(data["input_mean"], dtype=np.float64),
                input_std=np.array(data["input_std"], dtype=np.float64),
                target_mean=float(data["target_mean"]),
                target_std=float(data["target_std"]),
                n_samples=int(data.get("n_samples", 0)),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise DataError(f"malformed normaliser: {exc}", file=source) from exc

    def save(self, path: str | os.PathLike) -> None:
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Normalizer:
        return cls.from_dict(read_json(path, what="normaliser"), source=str(path))


class WindowDataset(Dataset):
    """Windows over the chosen scenarios; see the module docstring for the convention.

    ``scenario_ids=None`` takes every scenario. ``stride`` > 1 keeps every stride-th window
    start of each scenario (starting at its first row). Recordings without a target give
    ``y`` = NaN. In recordings with a target, windows whose F+1 targets contain a NaN
    (reference dropouts, ``read_recording(allow_target_nan=True)``) are left out unless
    ``skip_nan_target=False``. All recordings must share one sample rate, and with
    ``expected_rate_hz`` (the rate a model was trained at) that rate.

    Per-window metadata (arrays, one entry per window): :attr:`recording_index`,
    :attr:`scenario_index` (into :attr:`scenario_ids`) and :attr:`row_t` (row of t = L in
    its recording) — :meth:`window_table` puts them in a frame.
    """

    def __init__(
        self,
        recordings: Sequence[Recording],
        *,
        scenario_ids: Collection[str] | None = None,
        encoder_length: int = 100,
        context_length: int = 25,
        forecast_length: int = 5,
        normalizer: Normalizer,
        stride: int = 1,
        skip_nan_target: bool = True,
        expected_rate_hz: float | None = None,
    ) -> None:
        L, B, F = int(encoder_length), int(context_length), int(forecast_length)
        if L < 1 or B < 0 or F < 0:
            raise ConfigError(f"need L >= 1, B >= 0, F >= 0; got L={L}, B={B}, F={F}")
        if B >= L:
            raise ConfigError(f"decoder context B={B} must be shorter than the encoder L={L}")
        if stride < 1:
            raise ConfigError(f"stride must be >= 1, got {stride}")
        self.encoder_length, self.context_length, self.forecast_length = L, B, F
        self.stride = stride
        self.normalizer = normalizer
        self.recordings = list(recordings)
        segments = scenario_segments(self.recordings, scenario_ids)
        self.scenario_ids: list[str] = [seg.scenario_id for seg in segments]
        _check_common_rate(
            [self.recordings[i] for i in sorted({seg.recording for seg in segments})],
            expected_rate_hz,
        )
        self.inputs, self.target = self._concatenate(segments)
        rows = window_rows(
            self.recordings, segments, L, F, stride=stride, skip_nan_target=skip_nan_target
        )
        # A window's start s, as an index into the concatenated rows: t = L is row s+L-1.
        offset = np.cumsum([0, *(seg.stop - seg.start for seg in segments)])[:-1]
        first = np.array([seg.start for seg in segments], dtype=np.int64)
        self.starts = offset[rows.segment] + rows.row - first[rows.segment] - (L - 1)
        """Window start ``s`` as an index into :attr:`inputs`."""
        self.recording_index = rows.recording.astype(np.int32)
        self.scenario_index = rows.segment.astype(np.int32)
        self.row_t = rows.row
        self._x = torch.from_numpy(self.inputs)
        self._y = torch.from_numpy(self.target)
        self._enc_offsets = torch.arange(L)
        self._dec_offsets = torch.arange(L - 1 - B, L + F)
        self._y_offsets = torch.arange(L - 1, L + F)

    def _concatenate(self, segments: Sequence[Segment]) -> tuple[np.ndarray, np.ndarray]:
        """The normalised inputs ``(N, 9)`` float32 of all segments in one array (the only
        input storage), and β in rad ``(N,)`` float32 beside it (NaN without a target)."""
        total = sum(seg.stop - seg.start for seg in segments)
        inputs = np.empty((total, signals.N_INPUTS), dtype=np.float32)
        target = np.empty(total, dtype=np.float32)
        mean, std = self.normalizer.input_mean, self.normalizer.input_std
        offset = 0
        for i, a, b, _ in segments:
            rec = self.recordings[i]
            inputs[offset : offset + b - a] = (rec.inputs[a:b] - mean) / std
            target[offset : offset + b - a] = rec.target[a:b] if rec.target is not None else np.nan
            offset += b - a
        return inputs, target

    # ---------------------------------------------------------------- sizes

    @property
    def decoder_length(self) -> int:
        """B + F + 1 tokens."""
        return self.context_length + self.forecast_length + 1

    @property
    def target_mean(self) -> float:
        return self.normalizer.target_mean

    @property
    def target_std(self) -> float:
        return self.normalizer.target_std

    def __len__(self) -> int:
        return int(self.starts.size)

    # ---------------------------------------------------------------- access

    def get_batch(
        self, indices: np.ndarray | Sequence[int] | torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Windows ``indices`` stacked: x_enc (n, L, 9), x_dec (n, B+F+1, 9), y (n, F+1)."""
        idx = torch.as_tensor(np.asarray(indices, dtype=np.int64))
        if idx.numel() and (int(idx.min()) < -len(self) or int(idx.max()) >= len(self)):
            raise IndexError(f"window index out of range 0..{len(self) - 1}")
        s = torch.from_numpy(self.starts)[idx].unsqueeze(-1)
        x_enc = self._x[s + self._enc_offsets]
        x_dec = self._x[s + self._dec_offsets]
        if self.forecast_length:
            x_dec[..., self.context_length + 1 :, :] = 0.0
        y = self._y[s + self._y_offsets]
        return {"x_enc": x_enc, "x_dec": x_dec, "y": y}

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"window {i} out of range 0..{len(self) - 1}")
        batch = self.get_batch(np.array([i]))
        return {k: v[0] for k, v in batch.items()}

    def iter_batches(
        self, batch_size: int, *, shuffle: bool = False, seed: int = 0, drop_last: bool = False
    ):
        """Yield :meth:`get_batch` dicts over all windows (seeded shuffle when asked)."""
        order = (
            np.random.default_rng(seed).permutation(len(self)) if shuffle else np.arange(len(self))
        )
        stop = len(order) - (len(order) % batch_size if drop_last else 0)
        for a in range(0, stop, batch_size):
            yield self.get_batch(order[a : a + batch_size])

    # ---------------------------------------------------------------- metadata

    def window_info(self, i: int) -> tuple[int, str, int]:
        """(recording index, scenario id, row of t = L in that recording) of window i."""
        return (
            int(self.recording_index[i]),
            self.scenario_ids[int(self.scenario_index[i])],
            int(self.row_t[i]),
        )

    def window_table(self) -> pd.DataFrame:
        """One row per window: recording index/name, scenario id, row and time of t = L."""
        rec_names = np.array([r.name for r in self.recordings], dtype=object)
        times = np.empty(len(self))
        for i in np.unique(self.recording_index):
            sel = self.recording_index == i
            times[sel] = self.recordings[int(i)].time[self.row_t[sel]]
        return pd.DataFrame(
            {
                "recording_index": self.recording_index,
                "recording": rec_names[self.recording_index] if len(self) else [],
                "scenario_id": np.array(self.scenario_ids, dtype=object)[self.scenario_index]
                if len(self)
                else [],
                "row_t": self.row_t,
                "time_t": times,
            }
        )

    def nbytes(self) -> int:
        """Bytes held by the dataset's own arrays (inputs, target, index and metadata)."""
        return int(
            self.inputs.nbytes
            + self.target.nbytes
            + self.starts.nbytes
            + self.recording_index.nbytes
            + self.scenario_index.nbytes
            + self.row_t.nbytes
        )
