"""The fusions the sensor fits, as declared data, and the fitted-fusion record.

Each :class:`FusionSpec` says what a fusion is: its key in a sensor bundle, its name in
the report, its estimator class and parameters, the H columns it reads and which table
it belongs to. ``uahl fit`` fits every entry (in this order), the sensor bundle keeps
each fitted one as a :class:`FittedFusion`, and every list of fusion names (the fit, the
bundle, the streaming sensor, the ONNX export, the evaluation and the report) derives
from :data:`FUSIONS`. Adding a fusion is one entry here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from uahl.errors import ConfigError
from uahl.fusion.ablation import TABLE3_SUBSETS
from uahl.fusion.columns import EF_COLUMNS, GATED_COLUMNS, H_COLUMNS
from uahl.fusion.crossfit import ComponentFusion, CrossFitFusion
from uahl.fusion.deep import DeepFusion
from uahl.fusion.expert import ExpertFusion
from uahl.fusion.mixture import GaussianMixtureFusion
from uahl.fusion.precision import PF_COLUMNS, PrecisionFusion

KINDS = ("main", "variant", "ablation", "component")
"""``main``: a Table 1 row; ``variant``: beside Table 1; ``ablation``: a Table 3 row;
``component``: one component as an output (scored only when it is the sensor's output)."""
OUTPUT_KINDS = ("main", "variant", "component")
"""The kinds the sensor's output is chosen among (:func:`uahl.sensor.fit.choose_output`)."""


@dataclass(frozen=True)
class FusionSpec:
    name: str
    """Key in the sensor bundle (``DF``), its file name and ``--fusion`` value."""
    display: str
    """Name in tables and figures (``UAHL-DF``)."""
    estimator: type
    columns: tuple[str, ...]
    """The H columns the fusion reads, in order."""
    kind: str = "main"
    params: Mapping[str, Any] = field(default_factory=dict)
    """Estimator parameters besides the seed (``random_state``, set by the fit)."""
    fit_params: Mapping[str, str] = field(default_factory=dict)
    """Estimator parameter → the :class:`uahl.sensor.fit.FitConfig` field that sets it."""
    selects_on_check: bool = False
    """``fit`` takes the fusion-check data too (GF chooses its component count there)."""
    only_with_delta: str | None = None
    """Fitted only when this VMM-2 δ is the one the other fusions do not read (the same
    DF fed the other δ)."""
    cross_fit: bool = False
    """Cross-fitted over fusion_fit and fusion_check (:mod:`uahl.fusion.crossfit`)."""
    bounded: bool = False
    """The estimate stays between its components' (a convex combination: EF's blend, PF's
    precision weights, the gated DF's softmax, one component), however far its inputs
    lie outside the fit data. Only such fusions can be the sensor's output
    (:func:`uahl.sensor.fit.choose_output`)."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"fusion {self.name}: kind must be one of {KINDS}, got {self.kind!r}")


def _df(name: str, display: str, columns, kind: str, **kw) -> FusionSpec:
    return FusionSpec(name, display, DeepFusion, tuple(columns), kind, **kw)


UNCLIPPED = {"clip_estimates": False}
"""β columns pass unclipped (:mod:`uahl.fusion.scaling`); δ and context stay clipped."""
GATE = {"gate": True, "loss": "l1", "clip_estimates": False, "log_uncertainty": True}
"""The gated DF (:func:`uahl.fusion.deep.gate_mean`): L1 loss (the MAE it is judged by),
clipped-log δ, unclipped β."""
GF_PARAMS = {"n_components": "auto", "n_init": 3, "selection": "crps", **UNCLIPPED}
CONDITION_COLUMNS = ("speed", "abs_lat_acc")
"""Read by the recalibration only: one variance scale per Table 2 condition
(:func:`uahl.fusion.calibration.condition_groups`)."""
EF_CONDITIONED = (*EF_COLUMNS, "abs_lat_acc")

FUSION_SPECS: tuple[FusionSpec, ...] = (
    FusionSpec("EF", "UAHL-EF", ExpertFusion, EF_CONDITIONED, params={"choose_on_check": True},
               selects_on_check=True, bounded=True),
    FusionSpec("EF-paper", "UAHL-EF (paper rule)", ExpertFusion, EF_CONDITIONED, "variant",
               bounded=True),
    _df("DF", "UAHL-DF", H_COLUMNS, "main", params=UNCLIPPED, cross_fit=True),
    _df("GDF", "UAHL-GDF", GATED_COLUMNS, "main", params=GATE, cross_fit=True, bounded=True),
    _df("DF-paper", "UAHL-DF (paper, inputs clipped)", H_COLUMNS, "variant"),
    _df("DF-nll", "UAHL-DF (Gaussian NLL)", H_COLUMNS, "variant",
        params={"loss": "gaussian_nll", **UNCLIPPED}),
    _df("DF-pbb", "UAHL-DF (paper P_ββ)", (*H_COLUMNS[:5], "delta_vm2_paper"), "variant",
        params=UNCLIPPED, only_with_delta="delta_vm2_paper"),
    _df("DF-adaptive", "UAHL-DF (adaptive δ_vm2)", (*H_COLUMNS[:5], "delta_vm2_adaptive"),
        "variant", params=UNCLIPPED, only_with_delta="delta_vm2_adaptive"),
    _df("DF-ml-vm1", "DF (ML, VMM-1)", TABLE3_SUBSETS["ML+VMM-1"], "ablation", params=UNCLIPPED),
    _df("DF-ml-vm2", "DF (ML, VMM-2)", TABLE3_SUBSETS["ML+VMM-2"], "ablation", params=UNCLIPPED),
    _df("DF-vm1-vm2", "DF (VMM-1, VMM-2)", TABLE3_SUBSETS["VMM-1+VMM-2"], "ablation",
        params=UNCLIPPED),
    FusionSpec("GF", "UAHL-GF", GaussianMixtureFusion, H_COLUMNS, params=GF_PARAMS,
               fit_params={"candidates": "gf_components"}, selects_on_check=True),
    FusionSpec("PF", "UAHL-PF", PrecisionFusion, PF_COLUMNS, bounded=True, cross_fit=True),
    *(FusionSpec(f"only-{c}", f"{name} alone", ComponentFusion,
                 (f"beta_{c}", f"delta_{c}", *CONDITION_COLUMNS), "component",
                 params={"component": c}, bounded=True)
      for c, name in (("ml", "ML"), ("vm1", "VMM-1"), ("vm2", "VMM-2"))),
)  # fmt: skip
FUSIONS: dict[str, FusionSpec] = {spec.name: spec for spec in FUSION_SPECS}
MAIN_FUSIONS = tuple(spec.name for spec in FUSION_SPECS if spec.kind == "main")
"""The Table 1 fusions (EF, DF, GDF, GF, PF)."""
FUSION_CLASSES = {cls.__name__: cls for cls in dict.fromkeys(
    [*(s.estimator for s in FUSION_SPECS), CrossFitFusion])}  # fmt: skip
"""Estimator classes by class name (the ``class`` of a saved fusion file)."""


@dataclass(frozen=True)
class FittedFusion:
    """A fitted fusion of a sensor bundle: the estimator, the H columns it reads (in
    order), its display name and its kind (:data:`KINDS`)."""

    estimator: Any
    columns: tuple[str, ...]
    display: str
    kind: str = "variant"

    @property
    def nu(self) -> float:
        """ν of the predictive (Student-t tails of its recalibration); ``math.inf``
        (Gaussian) for an estimator without them."""
        return getattr(self.estimator, "predictive_nu", lambda: math.inf)()


def fitted(name: str, estimator: Any, columns=None) -> FittedFusion:
    """The bundle's record of the fitted fusion ``name``; display name, kind and (unless
    given) columns from its :data:`FUSIONS` entry. A name outside the registry keeps its
    name as display name and needs its columns."""
    spec = FUSIONS.get(name)
    if columns is None:
        if spec is None:
            raise ConfigError(f"fusion {name!r} is not in uahl.fusion.FUSIONS: give its columns")
        columns = spec.columns
    if spec is None:
        return FittedFusion(estimator, tuple(columns), name, "variant")
    return FittedFusion(estimator, tuple(columns), spec.display, spec.kind)


def by_kind(fusions: Mapping[str, FittedFusion], kind: str) -> dict[str, FittedFusion]:
    """The records of one kind, in the mapping's order."""
    return {name: f for name, f in fusions.items() if f.kind == kind}
