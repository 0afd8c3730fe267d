"""A tiny sensor for tests: a small simulated set, a 1-epoch tiny Informer*, all fusions."""

from __future__ import annotations

from pathlib import Path

from uahl.sensor.bundle import SensorBundle

#: A deliberately small Informer* (fast on one CPU core; not a useful model).
TINY_INFORMER = {"d_model": 16, "n_heads": 2, "d_ff": 32}


def tiny_data(directory: str | Path, seed: int = 0, hours: float = 0.05):
    """Simulate (or reuse) a small benchmark in ``directory``; its recordings."""
    from uahl.data.io import load_dataset
    from uahl.simulate import BenchmarkConfig, generate_benchmark

    directory = Path(directory)
    if (directory / "manifest.json").is_file():
        return load_dataset(directory)
    config = BenchmarkConfig.preset("small", hours=hours)
    return generate_benchmark(config, out_dir=directory, seed=seed, workers=1)


def tiny_bundle(tmp_path: str | Path, seed: int = 0) -> SensorBundle:
    """Fit and save a tiny sensor under ``tmp_path/sensor``; return it loaded back."""
    from uahl.data.splits import split_scenarios
    from uahl.sensor import load
    from uahl.sensor.fit import FitConfig, fit_sensor

    tmp_path = Path(tmp_path)
    recordings = tiny_data(tmp_path / "data", seed=seed)
    config = FitConfig(
        preset="compact",
        seed=seed,
        epochs=1,
        train_stride=10,
        model_overrides=dict(TINY_INFORMER),
        gf_components=(1, 2),
        ablations=False,
        progress=False,
    )
    # A larger validation share: the few short scenarios must feed fusion-fit and -check.
    split = split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=seed)
    fit_sensor(recordings, tmp_path / "sensor", config, split=split, echo=lambda _m: None)
    return load(tmp_path / "sensor")
