"""ReliefF against planted features and against skrebate's ReliefF on the same continuous data."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax.learning.relief import relieff, relieff_weights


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
# hits, see curiojax.learning.relief, so it is left out.)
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


def _weights_before(X, y, mask, k):
    """The implementation before issue 31 (every sample's differences to the whole set contracted with
    its signed neighbour weights: twice the n^2 d work): the reference of the gathered update."""
    from curiojax.learning.relief import _nearest
    X, y, mask = jnp.asarray(X, jnp.float32), jnp.asarray(y), jnp.asarray(mask, bool)
    n = X.shape[0]
    k = max(1, min(int(k), n - 1))
    lo = jnp.min(jnp.where(mask[:, None], X, jnp.inf), axis=0)
    span = jnp.max(jnp.where(mask[:, None], X, -jnp.inf), axis=0) - lo
    inv = jnp.where(span > 0, 1.0 / jnp.where(span > 0, span, 1.0), 0.0)
    Xs = jnp.where(mask[:, None], (X - jnp.where(jnp.isfinite(lo), lo, 0.0)) * inv, 0.0)
    idx = jnp.arange(n)

    def one(i):
        diff = jnp.abs(Xs[i] - Xs)                                   # (n, d)
        dist, other = diff.sum(axis=1), mask & (idx != i)
        coef = jnp.zeros(n, jnp.float32)
        for cand, sign in ((other & (y == y[i]), -1.0), (other & (y != y[i]), 1.0)):
            near, c = _nearest(dist, cand, k, sign)
            coef = coef.at[near].add(c)
        return jnp.where(mask[i], coef @ diff, 0.0)

    return jax.lax.map(one, idx).sum(0) / jnp.maximum(mask.sum(), 1)


@pytest.mark.parametrize("n, d, k, padded, n_minority", [(90, 400, 10, 0, None), (70, 300, 10, 13, None),
                                                         (50, 200, 10, 0, 3), (40, 100, 25, 5, 1)])
def test_gathered_update_equals_the_full_contraction(n, d, k, padded, n_minority):
    """Only the k hits and k misses of each sample carry weight: gathering them gives the weights of
    contracting every sample's differences to the whole set, to float32 rounding, and the same ranking.
    Offset, all-positive features (ranges in metres) and padded rows included."""
    X, y = _data(n, d, 5)
    X = X + 3.0
    if n_minority is not None:
        y = np.zeros_like(y)
        y[:n_minority] = 1
    mask = np.arange(n) < n - padded
    X[~mask] = 99.0    # padding must not move anything
    w = np.asarray(relieff_weights(X, y, mask, k))
    ref = np.asarray(_weights_before(X, y, mask, k))
    np.testing.assert_allclose(w, ref, rtol=1e-5, atol=1e-6)
    m = d // 10
    assert set(np.argsort(-w, kind="stable")[:m]) == set(np.argsort(-ref, kind="stable")[:m])


def test_vmapped_over_label_vectors_equals_one_label_vector_at_a_time():
    X, y = _data(60, 150, 2)
    Y = np.stack([y, 1 - y, (X[:, 0] > 0).astype(np.int32)])
    w = jax.jit(jax.vmap(lambda t: relieff_weights(X, t, None, 10)))(Y)
    for a in range(3):
        np.testing.assert_allclose(np.asarray(w[a]), np.asarray(relieff_weights(X, Y[a], None, 10)), rtol=1e-5, atol=1e-7)
