"""Training the sensor's networks: the ML component (one model, or the best of several
candidates on the validation split) and Table 1's baselines, all on one budget."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from uahl.data.recording import Recording
from uahl.data.splits import SplitManifest
from uahl.errors import ConfigError
from uahl.ml.registry import MODELS, ml_display_name
from uahl.sensor.bundle import Baseline
from uahl.sensor.fit_config import FitConfig
from uahl.timing import Stopwatch

RECIPE_KEYS = ("lr_schedule", "window_sampling", "rare_weight", "point_warmup_epochs")
"""The TrainConfig settings of the training recipe, recorded with every trained model."""


def train_model(
    name: str,
    recordings: Sequence[Recording],
    split: SplitManifest,
    work_dir: Path,
    config: FitConfig,
    *,
    output: str | None = None,
    resume: bool = False,
    as_ml_component: bool | None = None,
):
    """Train one registered model on the split; (model, normaliser, train info).

    ``as_ml_component`` (default: ``name`` is ``config.ml_model``) applies the ML
    component's training overrides (``ml_train_overrides``); its model overrides apply to
    ``config.ml_model`` alone. A model trained with another head than its default gets its
    own folder (``ann_sse-student_t`` beside the point baseline's ``ann_sse``)."""
    from uahl.ml.checkpoint import find_training_state, load_model
    from uahl.ml.pipeline import prepare_data
    from uahl.ml.registry import make_config
    from uahl.ml.trainer import LAST_DIR, TrainConfig, train

    kw = {} if output is None else {"output": output}
    if name == config.ml_model:
        kw.update(config.model_overrides or {})
    model_config = make_config(name, config.preset, **kw)
    overrides = config.train_overrides()
    if name == config.ml_model if as_ml_component is None else as_ml_component:
        overrides.update(config.ml_train_overrides or {})
    tc = TrainConfig.preset(config.preset, model_config, **overrides)
    data = prepare_data(
        list(recordings),
        model_config,
        split=split,
        seed=config.seed,
        train_stride=tc.train_stride,
        val_stride=tc.val_stride,
    )
    folder = work_dir / (name if output in (None, MODELS[name].default_output)
                         else f"{name}-{output}")
    # Resume only where an earlier run left a state (a first run starts fresh).
    resume = resume and find_training_state(folder / LAST_DIR) is not None
    result = train(
        name,
        model_config,
        data.train,
        data.validation,
        normalizer=data.normalizer,
        out_dir=folder,
        config=tc,
        resume=resume,
        device=config.device,
    )
    model, normalizer, _ = load_model(folder)
    info = {
        "train_windows": len(data.train),
        "validation_windows": len(data.validation),
        "train_stride": tc.train_stride,
        "val_stride": tc.val_stride,
        "epochs_max": tc.epochs,
        "epochs_run": len(result.history),
        "patience": tc.patience,
        "batch_size": tc.batch_size,
        "learning_rate": tc.learning_rate,
        **{key: getattr(tc, key) for key in RECIPE_KEYS},
        "student_t_loss": tc.student_t_loss,
        "best_epoch": result.best_epoch,
        "validation_mae_deg": _best_validation_mae(result),
        "stopped_early": result.stopped_early,
        "seconds": round(result.train_seconds, 1),
    }
    return model, normalizer, info


def _best_validation_mae(result) -> float | None:
    """The validation MAE (deg, against the reference β at t = L) of the kept epoch."""
    for row in result.history:
        if row.get("epoch") == result.best_epoch and row.get("val_mae_deg") is not None:
            return round(float(row["val_mae_deg"]), 5)
    return None


def train_ml_component(recordings, split, work_dir, config: FitConfig, report, resume, echo,
                       stopwatch: Stopwatch):
    """The sensor's ML component, with a Student-t head (the fusion needs δ_ml): ``ml_model``
    or, with ``ml_candidates``, the candidate of the lowest validation MAE against the
    reference β. Returns (name, model, normaliser, train info)."""
    names = list(dict.fromkeys((config.ml_model, *config.ml_candidates)))
    trained = {}
    for name in names:
        echo(f"  training {name} as the ML component ({config.preset} preset) ...")
        model, normalizer, info = train_model(
            name, recordings, split, work_dir, config, resume=resume, as_ml_component=True,
            output=None if MODELS[name].student_t else "student_t")  # fmt: skip
        if model.output != "student_t":
            raise ConfigError(f"the sensor's ML model needs a Student-t head; {name} has "
                              f"output={model.output!r}")  # fmt: skip
        trained[name] = (model, normalizer, info)
        stopwatch.lap(f"train_ml_{name}" if len(names) > 1 else "train_ml")
    chosen = _chosen_ml(trained)
    if len(names) > 1:
        scores = {n: t[2]["validation_mae_deg"] for n, t in trained.items()}
        report.choices["ml_component"] = {
            "chosen": chosen, "validation_mae_deg": scores,
            "criterion": "the lowest MAE against the reference β on the validation split "
                         "at t = L (the kept epoch of each)"}  # fmt: skip
        echo(f"  ML component: {chosen} (validation MAE "
             + ", ".join(f"{n} {v:.4f}°" for n, v in scores.items() if v is not None) + ")")
        for name, (_, _, info) in trained.items():
            if name != chosen:
                report.training[f"{ml_display_name(name)} (candidate)"] = info
    model, normalizer, info = trained[chosen]
    report.training[ml_display_name(chosen)] = info
    return chosen, model, normalizer, info


def _chosen_ml(trained: dict) -> str:
    """The first candidate of the lowest validation MAE (ties: the declared order)."""
    def key(item):
        mae = item[1][2]["validation_mae_deg"]
        return float("inf") if mae is None else mae
    return min(trained.items(), key=key)[0]


def train_baselines(recordings, split, work_dir, config: FitConfig, report, resume, echo,
                    stopwatch: Stopwatch) -> dict:  # fmt: skip
    """Table 1's baselines, each on the ML component's budget."""
    baselines = {}
    for name in config.baselines:
        echo(f"  training baseline {name} (same budget) ...")
        b_model, b_norm, b_info = train_model(name, recordings, split, work_dir, config,
                                              resume=resume, as_ml_component=False)  # fmt: skip
        display = MODELS[name].display_name
        baselines[display] = Baseline(name, b_model, b_norm)
        report.training[display] = b_info
        stopwatch.lap(f"train_{name}")
    return baselines
