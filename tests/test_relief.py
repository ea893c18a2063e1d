"""ReliefF against planted features and against skrebate's ReliefF on the same continuous data."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax.relief import relieff, relieff_weights


def _data(n, d, seed, relevant=(3, 17, 42)):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    y = (X[:, list(relevant)].sum(axis=1) + 0.2 * rng.normal(size=n) > 0).astype(np.int32)
    return X, y


def test_recovers_planted_features():
    X, y = _data(120, 200, 0)
    w, top = relieff(X, y, k=10, m=3)
    assert set(np.asarray(top).tolist()) == {3, 17, 42}
    assert np.all(np.asarray(w) <= 1) and np.all(np.asarray(w) >= -1)


# An imbalanced set (a class of 12 > k), and a class of one sample, which has no hits and clips the
# other class's misses to 1. (For a class of 2..k samples skrebate counts each sample as one of its own
# hits, see curiojax.relief, so it is left out.)
@pytest.mark.parametrize("n_minority", [None, 12, 1])
def test_agrees_with_skrebate(n_minority):
    skrebate = pytest.importorskip("skrebate")
    X, y = _data(60, 300, 1)
    if n_minority is not None:
        y = np.zeros_like(y)
        y[:n_minority] = 1
        X[:n_minority, :5] += 2.0
    # Every feature has 60 distinct values, above skrebate's categorical_threshold (10): all continuous.
    ref = skrebate.ReliefF(n_neighbors=10, n_features_to_select=50).fit(X.astype(np.float64), y)
    w, top = relieff(X, y, k=10, m=50)
    w = np.asarray(w, np.float64)
    assert np.corrcoef(w, ref.feature_importances_)[0, 1] >= 0.99
    assert len(set(np.asarray(top).tolist()) & set(ref.top_features_[:50].tolist())) / 50 >= 0.99
    np.testing.assert_allclose(w, ref.feature_importances_, atol=1e-5)


def test_mask_pads_sets_of_different_sizes():
    X, y = _data(80, 60, 2)
    sizes = jnp.array([30, 55, 80])
    masks = jnp.arange(80)[None] < sizes[:, None]
    batched = jax.vmap(lambda m: relieff_weights(X, y, m, 10))(masks)
    for i, s in enumerate([30, 55, 80]):
        np.testing.assert_allclose(batched[i], relieff_weights(X[:s], y[:s], None, 10), atol=1e-6)
        # Padding rows with other values must not leak in.
        Xp = np.array(X)
        Xp[s:] = 100.0
        np.testing.assert_allclose(relieff_weights(Xp, y, masks[i], 10), batched[i], atol=1e-6)


def test_one_class_set_prefers_features_constant_within_it():
    X, _ = _data(30, 20, 3, relevant=(1, 2))
    X[:, 7] = 1.5
    w = np.asarray(relieff_weights(X, np.ones(30, np.int32), None, 10))
    assert np.all(w <= 0) and w[7] == 0.0 and np.argmax(w) == 7
