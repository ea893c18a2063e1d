"""Balanced accuracy and ROC AUC against scikit-learn on random labels and tied decision values."""
import numpy as np
from sklearn.metrics import balanced_accuracy_score, roc_auc_score

from curiojax.learning import scores


def test_scores_match_scikit_learn_with_ties():
    rng = np.random.default_rng(0)
    for n, p in ((50, 0.5), (300, 0.08), (40, 0.9)):
        y = (rng.random(n) < p).astype(int)
        f = np.round(rng.normal(size=n) + 1.5 * y - 0.5, 1)        # rounded: many ties
        assert abs(scores.roc_auc(y, f) - roc_auc_score(y, f)) < 1e-12
        assert abs(scores.balanced_accuracy(y, f) - balanced_accuracy_score(y, f > 0)) < 1e-12
    assert scores.accuracy(np.array([1, 0, 1, 0]), np.array([0.5, 1.0, -0.2, 0.0])) == 0.5   # f = 0 is "blocked"
    y = np.array([0, 0, 1, 0])
    assert scores.balanced_accuracy(y, -np.ones(4)) == 0.5          # "always blocked" is no better than chance
    assert scores.roc_auc(np.zeros(4), np.arange(4)) is None


def test_batched_jax_scores_match_numpy():
    """`scores.batched` (JAX, R models at once) against the numpy scores row by row, ties and one class included."""
    import jax
    rng = np.random.default_rng(1)
    y = (rng.random(200) < 0.2).astype(np.int32)
    f = np.round(rng.normal(size=(5, 200)) + y, 1).astype(np.float32)
    f[3] = -1.0                                                         # a constant answer
    acc, bal, auc = (np.asarray(v) for v in jax.jit(scores.batched)(y, f))
    for r in range(5):
        assert abs(acc[r] - scores.accuracy(y, f[r])) < 1e-6
        assert abs(bal[r] - scores.balanced_accuracy(y, f[r])) < 1e-6
        assert abs(auc[r] - scores.roc_auc(y, f[r])) < 1e-5
    assert bal[3] == 0.5 and auc[3] == 0.5
    assert np.isnan(np.asarray(scores.batched(np.zeros(4, np.int32), f[:, :4])[2])).all()
