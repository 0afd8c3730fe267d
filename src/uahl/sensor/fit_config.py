"""What ``uahl fit`` runs (:class:`FitConfig`), what it records (:class:`FitReport`) and
the data's fingerprint: kept apart from the fit's steps so that every step module reads
one config."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from uahl.config import Config, Constraints, Interval, Options
from uahl.data.recording import Recording
from uahl.errors import ConfigError
from uahl.fusion import FUSIONS
from uahl.ml.registry import MODEL_NAMES
from uahl.sensor.ml_trust import PRIOR_S


@dataclass(frozen=True)
class FitConfig(Config):
    """What ``uahl fit`` runs; the ML budget applies to the sensor's model and baselines."""

    preset: str = "compact"
    ml_model: str = "informer_star"
    seed: int = 0
    epochs: int | None = None
    """Override the preset's epochs (every Table 1 model gets the same)."""
    train_stride: int | None = None
    """Override the preset's training-window stride."""
    patience: int | None = None
    baselines: tuple[str, ...] = ()
    """Registry names of baselines to train with the same budget (Table 1)."""
    ml_candidates: tuple[str, ...] = ()
    """Further registered networks to try as the sensor's ML component, each with a
    Student-t head and the ML model's budget; the sensor keeps the one (``ml_model``
    among them) with the lowest MAE against the reference β on the validation split at
    t = L — never the test split, never the exact β, which a user does not have
    (:func:`uahl.sensor.training.train_ml_component`). Empty: ``ml_model`` alone."""
    split_fractions: tuple[float, float, float] = (0.7, 0.1, 0.2)
    """Train / validation / test shares by duration when no split is given (70:10:20,
    docs/conventions.md)."""
    split_every_maneuver: bool = False
    """When no split is given: every maneuver with enough scenarios in every split and in
    both fusion halves (:func:`uahl.data.splits.split_scenarios`). Off by default: on the
    default benchmark it did not improve the sensor (docs/fusion.md, "A split with every
    maneuver")."""
    fusion_stride: int = 1
    """Every how many windows of fusion-fit / fusion-check enter D_f."""
    uncertainty_key: str = "delta_vm2"
    """VMM-2 δ for the fusions: ``delta_vm2`` (the paper's P_ββ), ``delta_vm2_adaptive``
    (the onboard remedy of uahl.physics), ``auto`` (the remedy when present). The default
    stays P_ββ: on the default benchmark the remedy did not improve DF (test MaxE 3.38° vs
    3.15°) and made the zero-shot real-sample fusions worse (DF MAE 0.51° vs 0.29°); the
    other δ is always fitted as a DF variant, so the report shows both."""
    default_fusion: str = "auto"
    """The sensor's output: ``auto`` (chosen on fusion_check, :func:`choose_output`) or a
    fusion key of :data:`uahl.fusion.FUSIONS`."""
    gf_components: tuple[int, ...] = (1, 2, 3, 4, 6, 8)
    ml_trust_prior_s: float | None = PRIOR_S
    """The online ML trust (:mod:`uahl.sensor.ml_trust`): its prior T₀ in seconds, or None
    for a sensor without it. Beyond the paper: on the real ReV-StED sample it moves every
    seed's output MAE below VMM-2's and its 90 % coverage above 0.80 (docs/fusion.md)."""
    ablations: bool = True
    model_overrides: dict | None = None
    """Config overrides of the sensor's ML model (e.g. a tiny Informer* for tests)."""
    ml_train_overrides: dict | None = None
    """TrainConfig overrides for the sensor's ML model alone (the baselines keep the
    preset), e.g. :data:`uahl.ml.trainer.STUDENT_T_RECIPE`."""
    progress: bool = True
    device: str | None = None
    workers: int = 1
    """Processes for the fusion fits (each fit seeds itself and runs on one thread, so the
    fitted fusions do not depend on the count)."""

    _constraints: ClassVar[Constraints] = {
        "preset": [Options(("compact", "paper"))],
        "workers": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
        "epochs": [None, Interval(int, 1, None)],
        "train_stride": [None, Interval(int, 1, None)],
        "patience": [None, Interval(int, 1, None)],
        "fusion_stride": [Interval(int, 1, None)],
        "ml_trust_prior_s": [None, Interval(float, 0, None, closed="neither")],
        "uncertainty_key": [Options(("auto", "delta_vm2", "delta_vm2_adaptive"))],
        "default_fusion": [Options(("auto", *FUSIONS))],
        "split_every_maneuver": [bool],
    }

    def _check(self) -> None:
        unknown = [m for m in (self.ml_model, *self.baselines, *self.ml_candidates)
                   if m not in MODEL_NAMES]
        if unknown:
            raise ConfigError(f"FitConfig: unknown model(s) {unknown}; known: {MODEL_NAMES}")
        if not self.gf_components or min(self.gf_components) < 1:
            raise ConfigError("FitConfig.gf_components needs positive component counts")
        if self.ml_train_overrides:
            from uahl.ml.trainer import TrainConfig

            try:  # TrainConfig's own validation: unknown keys and bad values are refused
                TrainConfig.from_dict(dict(self.ml_train_overrides))
            except ConfigError as exc:
                raise ConfigError(f"FitConfig.ml_train_overrides: {exc}") from None

    def train_overrides(self) -> dict[str, Any]:
        out: dict[str, Any] = {"seed": self.seed, "progress": self.progress}
        for key in ("epochs", "train_stride", "patience"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


@dataclass
class FitReport:
    timings_s: dict[str, float] = field(default_factory=dict)
    budget: dict[str, Any] = field(default_factory=dict)
    training: dict[str, dict[str, Any]] = field(default_factory=dict)
    fusion_data: dict[str, int] = field(default_factory=dict)
    choices: dict[str, Any] = field(default_factory=dict)


def fingerprint(recordings: Sequence[Recording]) -> str:
    """SHA-256 over every recording's name, time, inputs, target and scenarios."""
    h = hashlib.sha256()
    for rec in recordings:
        h.update(rec.name.encode())
        for a in (rec.time, rec.inputs, rec.target if rec.has_target else np.empty(0)):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        for sc in rec.scenarios:
            h.update(f"{sc.scenario_id}:{sc.start}:{sc.stop}:{sc.maneuver}".encode())
    return h.hexdigest()
