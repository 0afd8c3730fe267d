"""scikit-learn's estimator checks for DF and GF (small budgets through hyper-parameters)."""

from sklearn.utils.estimator_checks import parametrize_with_checks

from uahl.fusion import DeepFusion, GaussianMixtureFusion


@parametrize_with_checks(
    [DeepFusion(epochs=40, batch_size=32, lr=1e-2), GaussianMixtureFusion(n_components=2)]
)
def test_sklearn_compatible(estimator, check):
    check(estimator)
