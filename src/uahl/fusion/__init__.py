"""Uncertainty-aware hybrid fusion of the ML model and the two VMMs (paper Eqs. 11–13).

* :class:`ExpertFusion` (EF, Eq. 11) on ``EF_COLUMNS``;
* :class:`DeepFusion` (DF, Eq. 12) and :class:`GaussianMixtureFusion` (GF, Eq. 13) on any
  subset of ``H_COLUMNS``;
* :class:`PrecisionFusion` (PF, beyond the paper): the components' inverse-variance
  weighted mean, on ``PF_COLUMNS``.

All are scikit-learn regressors: ``predict(X)`` is the paper's β (rad),
``predict(X, return_var=True)`` adds a variance (rad²), ``recalibrate(X_check, y_check)``
fits its documented variance map on fusion_check. ``save_fusion`` / ``load_fusion``
store them as JSON + safetensors. :data:`FUSIONS` declares the fusions a sensor fits
(:mod:`uahl.fusion.registry`). See docs/fusion.md.
"""

from uahl.fusion.ablation import TABLE3_SUBSETS, table3_ablation
from uahl.fusion.calibration import Recalibration, VarianceMap
from uahl.fusion.columns import (
    CONTEXT_COLUMNS,
    EF_COLUMNS,
    GATED_COLUMNS,
    H_COLUMNS,
    column_indices,
    column_value,
    fusion_matrix,
)
from uahl.fusion.crossfit import ComponentFusion, CrossFitFusion, cross_fit
from uahl.fusion.deep import DeepFusion, row_predictor
from uahl.fusion.expert import ExpertFusion
from uahl.fusion.mixture import GaussianMixtureFusion, mixture_mode, select_components
from uahl.fusion.persistence import load_fusion, save_fusion
from uahl.fusion.precision import PF_COLUMNS, PrecisionFusion
from uahl.fusion.registry import (
    FUSION_CLASSES,
    FUSION_SPECS,
    FUSIONS,
    MAIN_FUSIONS,
    OUTPUT_KINDS,
    FittedFusion,
    FusionSpec,
    fitted,
)

__all__ = [
    "CONTEXT_COLUMNS",
    "EF_COLUMNS",
    "GATED_COLUMNS",
    "OUTPUT_KINDS",
    "PF_COLUMNS",
    "ComponentFusion",
    "CrossFitFusion",
    "column_value",
    "cross_fit",
    "FUSIONS",
    "FUSION_CLASSES",
    "FUSION_SPECS",
    "H_COLUMNS",
    "MAIN_FUSIONS",
    "TABLE3_SUBSETS",
    "DeepFusion",
    "ExpertFusion",
    "FittedFusion",
    "FusionSpec",
    "GaussianMixtureFusion",
    "PrecisionFusion",
    "Recalibration",
    "VarianceMap",
    "column_indices",
    "fitted",
    "fusion_matrix",
    "load_fusion",
    "mixture_mode",
    "row_predictor",
    "save_fusion",
    "select_components",
    "table3_ablation",
]
