"""Model names of the CLI and checkpoints → config class and model class.

``informer_star`` is the paper's model (Student-t head), ``informer`` the vanilla
baseline (point output, MSE), ``dnn``, ``ann_sse``, ``rann`` the data-driven baselines
(point output by default). Every model takes ``output="student_t"`` or ``"point"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from uahl.errors import ConfigError
from uahl.ml.baselines import ANNSSE, RANN, ANNSSEConfig, DNNConfig, DynamicNN, RANNConfig
from uahl.ml.informer import Informer, InformerConfig
from uahl.ml.interface import SideslipModel, WindowSpec

MODEL_NAMES: tuple[str, ...] = ("informer_star", "informer", "dnn", "ann_sse", "rann")
PRESETS: tuple[str, ...] = ("paper", "compact")

_CONFIGS: dict[str, type[WindowSpec]] = {
    "informer_star": InformerConfig,
    "informer": InformerConfig,
    "dnn": DNNConfig,
    "ann_sse": ANNSSEConfig,
    "rann": RANNConfig,
}
_MODELS: dict[str, type[SideslipModel]] = {
    "informer_star": Informer,
    "informer": Informer,
    "dnn": DynamicNN,
    "ann_sse": ANNSSE,
    "rann": RANN,
}
DEFAULT_OUTPUT: dict[str, str] = {
    "informer_star": "student_t",
    "informer": "point",
    "dnn": "point",
    "ann_sse": "point",
    "rann": "point",
}
"""The paper's head of each model: Informer* Student-t, the baselines a point (MSE)."""


def _check_name(name: str) -> None:
    if name not in _CONFIGS:
        raise ConfigError(f"unknown model {name!r}; known: {', '.join(MODEL_NAMES)}")


def make_config(
    name: str, preset: str = "paper", *, output: str | None = None, **overrides: Any
) -> WindowSpec:
    """The config of model ``name`` for a preset (baselines are the same in both presets:
    they are already CPU-sized). ``output``: ``"student_t"`` or ``"point"`` (None: the
    model's default, :data:`DEFAULT_OUTPUT`)."""
    _check_name(name)
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    fields = {"output": output or DEFAULT_OUTPUT[name], **overrides}
    if name in ("informer_star", "informer"):
        return InformerConfig.preset(preset, **fields)
    return _CONFIGS[name](**fields)


def config_from_dict(name: str, data: Mapping[str, Any], *, source: str = "<dict>") -> WindowSpec:
    """The config of model ``name`` from JSON; unknown keys are a ConfigError."""
    _check_name(name)
    return _CONFIGS[name].from_dict(data, source=source)


def build_model(name: str, config: WindowSpec) -> SideslipModel:
    """A freshly initialised model (seed torch first for reproducible weights)."""
    _check_name(name)
    if not isinstance(config, _CONFIGS[name]):
        raise ConfigError(
            f"model {name!r} needs a {_CONFIGS[name].__name__}, got {type(config).__name__}"
        )
    return _MODELS[name](config)  # type: ignore[arg-type]
