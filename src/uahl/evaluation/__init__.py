"""One evaluator for every estimator (Tables 1-3, uncertainty scores, figures, report)."""

from uahl.data.window_rows import WindowSet, window_set
from uahl.evaluation.core import Evaluation, evaluate, mae_by_beta_bin
from uahl.evaluation.scores import Prediction

__all__ = ["Evaluation", "Prediction", "WindowSet", "evaluate", "mae_by_beta_bin", "window_set"]
