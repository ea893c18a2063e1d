"""The online SVM against scikit-learn's LinearSVC, and the curiosity rule's bookkeeping."""
import math

import jax
import numpy as np
import pytest

from curiojax import learner


def _seen(res, n):
    """(n,) bool the pool samples labelled (bootstrap and interactions) in a one-run StreamResult."""
    seen = np.zeros(n, bool)
    seen[np.asarray(res.final.pos[0])[:int(res.interactions[0])]] = True
    return seen


def _replay(X, y, nb, tau, top, C=1.0, reprocess=4, tol=1e-3):
    """The curious rule in float64 numpy, written from the module docstring: the labelled positions in
    order and the final w, b."""
    X, s_all = X.astype(np.float64), 2.0 * y - 1.0
    pos, alpha, F = list(range(nb)), np.zeros(nb), np.zeros(nb)

    def greedy(pos, alpha, F):
        Z = X[pos]
        K = Z @ Z.T + 1
        s = s_all[pos]
        g = s * F - 1
        pg = np.where(alpha <= 0, np.minimum(g, 0), np.where(alpha >= C, np.maximum(g, 0), g))
        i = int(np.argmax(pg * pg / np.diag(K)))
        d = np.clip(alpha[i] - g[i] / K[i, i], 0, C) - alpha[i]
        alpha[i] += d
        return F + d * s[i] * K[i], np.abs(pg).max()

    for _ in range(5000):
        F_new, worst = greedy(pos, alpha, F)
        if worst < tol:
            break
        F = F_new
    for p in range(nb, len(X)):
        if len(pos) >= top:
            break
        sa = alpha * s_all[pos]
        f = X[p] @ (sa @ X[pos]) + sa.sum()
        if abs(f) >= tau:
            continue
        pos.append(p)
        alpha, F = np.append(alpha, 0.0), np.append(F, f)
        Z = X[pos]
        g = s_all[p] * f - 1
        d = np.clip(-g / (X[p] @ X[p] + 1), 0, C)
        alpha[-1] = d
        F = F + d * s_all[p] * (Z @ X[p] + 1)
        for _ in range(reprocess):
            F, _ = greedy(pos, alpha, F)
    sa = alpha * s_all[pos]
    return pos, sa @ X[pos], sa.sum()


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
    seen = _seen(res, len(X))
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
    assert int(res.interactions[0]) == 40 and int(res.candidates[0]) == 300
    np.testing.assert_array_equal(res.snapshots[0, 0], res.final.alpha[0])
    # 100 interactions never happen: the checkpoint holds the final model and says so.
    assert res.reached[0].tolist() == [True, False]
    np.testing.assert_array_equal(res.snapshots[0, 1], res.final.alpha[0])
    assert res.consumed[0].tolist() == [40, 300]


def test_tau_inf_interacts_with_every_candidate_and_bootstrap_counts():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=50, tau=math.inf, checkpoints=(10, 50, 51, 200, 300))
    assert int(res.interactions[0]) == 300 and _seen(res, len(X)).all()
    assert res.reached.all()
    # Checkpoints at or below n_bootstrap hold the bootstrap model; after it one candidate per interaction.
    assert res.consumed[0].tolist() == [50, 50, 51, 200, 300]
    np.testing.assert_array_equal(res.snapshots[0, 0], res.snapshots[0, 1])
    assert not np.array_equal(res.snapshots[0, 1], res.snapshots[0, 2])


def test_learning_stops_at_the_last_checkpoint_with_the_same_models():
    """The stream ends once the last checkpoint is learnt (its slots: the labelled samples up to it), and
    the models up to there are those of a stream that goes on."""
    X, y = _data()
    _, _, short = learner.fit_online(X, y, n_bootstrap=50, tau=math.inf, checkpoints=(80, 120))
    _, _, full = learner.fit_online(X, y, n_bootstrap=50, tau=math.inf, checkpoints=(80, 120, 300))
    assert short.snapshots.shape[-1] == 120 and int(short.interactions[0]) == 120
    assert int(short.candidates[0]) == 120 and int(full.candidates[0]) == 300
    w_s, b_s = learner.weights(short)
    w_f, b_f = learner.weights(full)
    np.testing.assert_allclose(w_s[0], w_f[0, :2], atol=1e-6)
    np.testing.assert_allclose(b_s[0], b_f[0, :2], atol=1e-6)


def test_running_model_is_the_primal_of_its_dual():
    """w and b, moved at every coordinate step, equal sum alpha s z and sum alpha s of the final slots
    (numpy, float64), and F holds the labelled samples' decision values."""
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=30, tau=0.7, checkpoints=(150,))
    f = jax.tree.map(lambda v: np.asarray(v[0], np.float64), res.final)
    k = int(f.count)
    sa = f.alpha[:k] * f.s[:k]
    Z = X[f.pos[:k].astype(int)].astype(np.float64)
    np.testing.assert_allclose(f.w, sa @ Z, atol=1e-4)
    np.testing.assert_allclose(f.b, sa.sum(), atol=1e-4)
    np.testing.assert_allclose(f.F[:k], Z @ f.w + f.b, atol=1e-3)
    np.testing.assert_allclose(f.Z[:k], Z, atol=0)


def test_curiosity_band_skips_confident_candidates():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, n_bootstrap=50, tau=0.5, checkpoints=(100, 300))
    assert 100 < int(res.interactions[0]) < 300 and int(res.candidates[0]) == 300
    assert int(res.consumed[0, 0]) > 100  # more than one candidate per interaction
    # The same stream replayed in float64 numpy (`_replay`): the same candidates, in the same order.
    pos, w, b = _replay(X, y, 50, 0.5, 300)
    k = int(res.interactions[0])
    assert np.asarray(res.final.pos[0, :k]).tolist() == pos
    np.testing.assert_allclose(np.asarray(res.final.w[0]), w, atol=1e-4)
    alpha = np.asarray(res.final.alpha[0])
    assert np.all(alpha >= 0) and np.all(alpha <= 1.0) and np.all(alpha[int(res.interactions[0]):] == 0)


def test_lasvm_rule_queries_the_least_confident_of_its_draws():
    X, y = _data()
    _, _, res = learner.fit_online(X, y, 50, rule="lasvm", checkpoints=(60, 300), key=jax.random.key(1))
    assert int(res.interactions[0]) == 300 and int(res.candidates[0]) == 300  # every pick is an interaction
    assert _seen(res, len(X)).all()
    # With draws that cover the pool, the first query is the unused candidate closest to the boundary
    # of the bootstrap model (numpy: its w and b on every unused candidate).
    cfg = learner.SVMConfig(lasvm_candidates=5000)
    w0, b0, boot = learner.fit_online(X, y, 50, tau=0.0, checkpoints=(50,), cfg=cfg)
    _, _, one = learner.fit_online(X, y, 50, rule="lasvm", checkpoints=(51,), key=jax.random.key(1), cfg=cfg)
    f = X[50:] @ np.asarray(w0, np.float64) + float(b0)
    assert int(one.final.pos[0, 50]) == 50 + int(np.argmin(np.abs(f)))
