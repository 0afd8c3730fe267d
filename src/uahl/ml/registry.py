"""The ML models as declared data: one entry per model name of the CLI and checkpoints.

``informer_star`` is the paper's model (Student-t head), ``informer`` the vanilla
baseline (point output, MSE), ``dnn``, ``ann_sse``, ``rann`` the data-driven baselines
(point output by default). Every model takes ``output="student_t"`` or ``"point"``.

:data:`MODELS` is the one list: every other list of model names (the CLI's choices,
Table 1's baselines and their display names, the ML row's name) derives from it. It is
declared in Table 1's order. The config and model classes are named by module and
attribute and imported when first asked for, so that this module (and with it the
CLI's ``--help``) needs no torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from uahl.errors import ConfigError

PRESETS: tuple[str, ...] = ("paper", "compact")


@dataclass(frozen=True)
class ModelEntry:
    """One registered model: its classes, its Table 1 name and its paper defaults."""

    name: str
    display_name: str
    """The model's name in Table 1 and the report."""
    module: str
    """The module holding ``config`` and ``model``."""
    config: str
    model: str
    baseline: bool
    """A Table 1 baseline (trained with the sensor's budget by ``uahl fit --baselines``)."""
    default_output: str
    """The paper's head: ``"student_t"`` or ``"point"`` (trained by MSE)."""

    @property
    def student_t(self) -> bool:
        """Whether the model has a Student-t head by default (gives δ_ml to the fusion)."""
        return self.default_output == "student_t"

    @property
    def config_class(self) -> type:
        return getattr(importlib.import_module(self.module), self.config)

    @property
    def model_class(self) -> type:
        return getattr(importlib.import_module(self.module), self.model)


MODELS: dict[str, ModelEntry] = {
    e.name: e
    for e in (
        ModelEntry("dnn", "DNN", "uahl.ml.baselines", "DNNConfig", "DynamicNN",
                   baseline=True, default_output="point"),
        ModelEntry("ann_sse", "ANN-SSE", "uahl.ml.baselines", "ANNSSEConfig", "ANNSSE",
                   baseline=True, default_output="point"),
        ModelEntry("rann", "RANN", "uahl.ml.baselines", "RANNConfig", "RANN",
                   baseline=True, default_output="point"),
        ModelEntry("informer", "Informer", "uahl.ml.informer", "InformerConfig", "Informer",
                   baseline=True, default_output="point"),
        ModelEntry("informer_star", "Informer*", "uahl.ml.informer", "InformerConfig",
                   "Informer", baseline=False, default_output="student_t"),
    )
}  # fmt: skip

MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
BASELINES: tuple[str, ...] = tuple(n for n, e in MODELS.items() if e.baseline)
"""Table 1's baselines, in Table 1's order."""
BASELINE_DISPLAY_NAMES: tuple[str, ...] = tuple(MODELS[n].display_name for n in BASELINES)
DEFAULT_OUTPUT: dict[str, str] = {n: e.default_output for n, e in MODELS.items()}
"""The paper's head of each model: Informer* Student-t, the baselines a point (MSE)."""


def entry(name: str) -> ModelEntry:
    """The registered model ``name``; an unknown name is a ConfigError listing the known."""
    if name not in MODELS:
        raise ConfigError(f"unknown model {name!r}; known: {', '.join(MODEL_NAMES)}")
    return MODELS[name]


def ml_display_name(name: str) -> str:
    """The sensor's ML row: ``ML (Informer*)`` for the paper's model; a model given a
    Student-t head for the sensor is starred too: ``ML (ANN-SSE*)``."""
    base = MODELS[name].display_name if name in MODELS else name
    return f"ML ({base if base.endswith('*') else base + '*'})"


def make_config(name: str, preset: str = "paper", *, output: str | None = None,
                **overrides: Any):  # fmt: skip
    """The config of model ``name`` for a preset (a config class without ``preset`` is the
    same in both: the baselines are already CPU-sized). ``output``: ``"student_t"`` or
    ``"point"`` (None: the model's default, :attr:`ModelEntry.default_output`)."""
    e = entry(name)
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    fields = {"output": output or e.default_output, **overrides}
    cls = e.config_class
    return cls.preset(preset, **fields) if hasattr(cls, "preset") else cls(**fields)


def config_from_dict(name: str, data: Mapping[str, Any], *, source: str = "<dict>"):
    """The config of model ``name`` from JSON; unknown keys are a ConfigError."""
    return entry(name).config_class.from_dict(data, source=source)


def build_model(name: str, config):  # noqa: ANN001
    """A freshly initialised model (seed torch first for reproducible weights); a config
    with ``mirror=True`` gives it wrapped in :class:`uahl.ml.symmetry.MirrorSymmetric`."""
    e = entry(name)
    if not isinstance(config, e.config_class):
        raise ConfigError(
            f"model {name!r} needs a {e.config}, got {type(config).__name__}"
        )
    model = e.model_class(config)
    if getattr(config, "mirror", False):
        from uahl.ml.symmetry import MirrorSymmetric

        model = MirrorSymmetric(model)
    return model
