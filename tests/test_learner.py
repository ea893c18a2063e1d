"""The online SVM against scikit-learn's LinearSVC, and the curiosity rule's bookkeeping."""
import math

import jax
import numpy as np
import pytest

from curiojax import learner


def _data(n=300, d=200, noise=0.5, seed=0):
    """More features than samples, as in the paper (2,500 selected features, <= 500 labels)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    y = (X @ rng.normal(size=d) / np.sqrt(d) + noise * rng.normal(size=n) > 0).astype(np.int32)
    return X, y


@pytest.mark.parametrize("tau", [math.inf, 0.5])
def test_online_model_matches_linear_svc_on_seen_samples(tau):
    svm = pytest.importorskip("sklearn.svm")
    X, y = _data()
    w, b, res = learner.fit_online(X, y, n_bootstrap=50, tau=tau)
    seen = np.asarray(res.final.seen)
    assert seen.sum() > 100
    ref = svm.LinearSVC(C=1.0, loss="hinge", tol=1e-6, max_iter=100_000).fit(X[seen], y[seen])
    online = np.mean((X[seen] @ np.asarray(w) + float(b) > 0) == y[seen])
    assert abs(online - ref.score(X[seen], y[seen])) <= 0.01


def test_bootstrap_converges_to_linear_svc():
    svm = pytest.importorskip("sklearn.svm")
    X, y = _data(n=200, d=40, noise=0.3, seed=1)
    w, b, res = learner.fit_online(X, y, n_bootstrap=80, tau=0.0)
    ref = svm.LinearSVC(C=1.0, loss="hinge", tol=1e-6, max_iter=100_000).fit(X[:80], y[:80])
    np.testing.assert_allclose(np.asarray(w), ref.coef_[0], atol=2e-2, rtol=2e-2)
    np.testing.assert_allclose(float(b), ref.intercept_[0], atol=2e-2)


def test_tau_zero_makes_no_update_after_bootstrap():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=40, tau=0.0, checkpoints=(40, 100))
    assert int(res.interactions) == 40 and int(res.candidates) == 300
    np.testing.assert_array_equal(res.snapshots[0], res.final.alpha)
    # 100 interactions never happen: the checkpoint holds the final model and says so.
    assert res.reached.tolist() == [True, False]
    np.testing.assert_array_equal(res.snapshots[1], res.final.alpha)
    assert res.consumed.tolist() == [40, 300]


def test_tau_inf_interacts_with_every_candidate_and_bootstrap_counts():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=50, tau=math.inf, checkpoints=(10, 50, 51, 200, 300))
    assert int(res.interactions) == 300 and bool(res.final.seen.all())
    assert res.reached.all()
    # Checkpoints at or below n_bootstrap hold the bootstrap model; after it one candidate per interaction.
    assert res.consumed.tolist() == [50, 50, 51, 200, 300]
    np.testing.assert_array_equal(res.snapshots[0], res.snapshots[1])
    assert not np.array_equal(res.snapshots[1], res.snapshots[2])


def test_curiosity_band_skips_confident_candidates():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=50, tau=0.5, checkpoints=(100,))
    assert 50 < int(res.interactions) < 300 and int(res.candidates) == 300
    assert int(res.consumed[0]) > 100  # more than one candidate per interaction
    alpha = np.asarray(res.final.alpha)
    assert np.all(alpha >= 0) and np.all(alpha <= 1.0) and np.all(alpha[~np.asarray(res.final.seen)] == 0)


def test_lasvm_rule_queries_the_least_confident_of_its_draws():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, 50, rule="lasvm", checkpoints=(60,), key=jax.random.key(1))
    assert int(res.interactions) == 300 and int(res.candidates) == 300  # every pick is an interaction
    # With draws that cover the pool, the first query is the unused candidate closest to the boundary.
    cfg = learner.SVMConfig(lasvm_candidates=5000)

    @jax.jit
    def first_pick(X, y):
        gram = learner.Gram.of(X)
        boot = learner.bootstrap(gram, y, 50, cfg)
        res = learner.stream(gram, y, boot, 50, learner.LASVM, np.float32(np.inf), jax.random.key(1), (51,),
                             cfg, n_steps=1, rules=frozenset({learner.LASVM}))
        return boot.F, res.final.seen

    F, seen = first_pick(X, y)
    assert np.flatnonzero(np.asarray(seen)[50:]).tolist() == [int(np.argmin(np.abs(np.asarray(F)[50:])))]
