"""Model names of the CLI and checkpoints → config class and model class.

``informer_star`` is the paper's model (Student-t head), ``informer`` the vanilla
baseline (point output, MSE), ``dnn``, ``ann_sse``, ``rann`` the data-driven baselines.
"""

from __future__ import annotations

from typing import Any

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


def _check_name(name: str) -> None:
    if name not in _CONFIGS:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODEL_NAMES)}")


def make_config(name: str, preset: str = "paper", **overrides: Any) -> WindowSpec:
    """The config of model ``name`` for a preset (baselines are the same in both presets:
    they are already CPU-sized)."""
    _check_name(name)
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    if name in ("informer_star", "informer"):
        output = "student_t" if name == "informer_star" else "point"
        return InformerConfig.preset(preset, **{"output": output, **overrides})
    return _CONFIGS[name](**overrides)


def config_from_dict(name: str, data: dict[str, Any]) -> WindowSpec:
    _check_name(name)
    return _CONFIGS[name](**data)


def build_model(name: str, config: WindowSpec) -> SideslipModel:
    """A freshly initialised model (seed torch first for reproducible weights)."""
    _check_name(name)
    if name in ("informer_star", "informer"):
        assert isinstance(config, InformerConfig)
        expected = "student_t" if name == "informer_star" else "point"
        if config.output != expected:
            raise ValueError(f"model {name!r} needs output={expected!r}, got {config.output!r}")
        return Informer(config)
    classes = {"dnn": DynamicNN, "ann_sse": ANNSSE, "rann": RANN}
    return classes[name](config)  # type: ignore[arg-type]
