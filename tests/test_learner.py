"""The online SVM against independent oracles, for both biases: scikit-learn's LinearSVC (regularised
bias) and SVC (free bias, libsvm as LASVM), float64 numpy replays of the curious rule written from the
algorithms' descriptions, the KKT violation it reports; and the curiosity rule's bookkeeping.

Compiles dominate the run time: the runs go through `_fit` (cached), whose few configurations and
checkpoint tuples are shared by the tests (tau, the data and the key are traced, not static)."""
import functools
import math

import jax
import numpy as np
import pytest

from curiojax.learning import learner
from curiojax.learning.stream import fit_online, weights

C = 1.0
FREE = learner.SVMConfig()                            # the default: LASVM's free bias
REG = learner.SVMConfig(bias="regularised")           # liblinear's bias, b = sum alpha s
OLD = learner.SVMConfig(bias="regularised", reprocess=4, finish=0)   # the old default
# A budget that every label's REPROCESS ends within on `_data` (<= ~3,000 pair steps, float64 replay), so
# that the path does not hang on ties (see `test_free_curious_rule_matches_float64_replay`); and none
# (PROCESS only, checkpoints not finished either).
CONVERGED = learner.SVMConfig(reprocess=5000)
NONE = learner.SVMConfig(reprocess=0, finish=0)
NB = 50
CKPT = (10, 50, 51, 200, 300)      # the free-bias runs' checkpoints (one compile per configuration)
REG_CKPT = (100, 200, 300)         # the regularised runs'


def _data(n=300, d=200, noise=0.5, seed=0):
    """More features than samples, as in the paper (2,500 selected features, <= 500 labels)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    y = (X @ rng.normal(size=d) / np.sqrt(d) + noise * rng.normal(size=n) > 0).astype(np.int32)
    return X, y


def _pools():
    X, y = _data()
    return {"plain": (X, y), "offset": (X + 5.0, y), "uncentred": (X * 0.3 + 5.0, y),
            "low_d": _data(n=200, d=40, noise=0.3, seed=1)}


POOLS = _pools()


@functools.lru_cache(maxsize=None)
def _fit(pool, tau, cfg=FREE, checkpoints=CKPT, n_bootstrap=NB, rule="curious", key=0):
    """One run of `fit_online` on POOLS[pool], kept for the module's other tests."""
    X, y = POOLS[pool]
    return fit_online(X, y, n_bootstrap=n_bootstrap, tau=tau, rule=rule, key=jax.random.key(key),
                              checkpoints=checkpoints, cfg=cfg)


def _seen(res, n):
    """(n,) bool the pool samples labelled (bootstrap and interactions) in a one-run StreamResult."""
    seen = np.zeros(n, bool)
    seen[np.asarray(res.final.pos[0])[:int(res.interactions[0])]] = True
    return seen


# ----------------------------------------------------------------------------------------------
# The oracles, float64 numpy. Slots grow as samples are labelled: features Z, labels s = +-1, kernel
# K = Z Z^T + 1, decision values F = K (alpha s).

class _Slots:
    def __init__(self, X, y, nb, top):
        self.X, self.s_all = X.astype(np.float64), 2.0 * np.asarray(y, np.float64) - 1.0
        L = max(nb, min(top, len(X)))
        self.Z, self.K = np.zeros((L, X.shape[1])), np.ones((L, L))
        self.s, self.alpha, self.F = np.zeros(L), np.zeros(L), np.zeros(L)
        self.Z[:nb], self.s[:nb] = self.X[:nb], self.s_all[:nb]
        self.K[:nb, :nb] += self.Z[:nb] @ self.Z[:nb].T
        self.pos, self.k = list(range(nb)), nb

    def add(self, p):
        """Stream position p joins with alpha 0, F from its kernel row."""
        k = self.k
        self.Z[k], self.s[k] = self.X[p], self.s_all[p]
        row = self.Z[:k + 1] @ self.X[p] + 1.0
        self.K[k, :k + 1] = self.K[:k + 1, k] = row
        self.F[k] = (self.alpha[:k] * self.s[:k]) @ row[:k]
        self.pos.append(p)
        self.k = k + 1
        return k

    def w(self):
        return (self.alpha[:self.k] * self.s[:self.k]) @ self.Z[:self.k]


def _reg_projected_gradient(alpha, s, F):
    g = s * F - 1.0
    return np.where(alpha <= 0, np.minimum(g, 0), np.where(alpha >= C, np.maximum(g, 0), g))


def _budget(cfg, k, checkpoints):
    """REPROCESS steps allowed after the label that makes k: cfg.reprocess, max(finish, reprocess) where
    k is a checkpoint (its model is scored: finished to tol)."""
    return max(cfg.finish, cfg.reprocess) if k in checkpoints else cfg.reprocess


def _replay(X, y, nb, tau, checkpoints, cfg):
    """The regularised-bias curious rule (liblinear's dual coordinate steps, Hsieh et al. 2008): the
    labelled positions in order and the final w, b. Bootstrap: greedy steps (the largest PG^2 / K_ii)
    while max |PG| >= tol, at most bootstrap_steps; each label: PROCESS (the exact step on the new slot),
    then REPROCESS greedy steps while max |PG| >= tol, at most `_budget`; f = w.z + sum alpha s. Learning
    stops at the last checkpoint."""
    assert cfg.bias == "regularised" and cfg.C == C
    tol, top = 0.5 * cfg.tol, max(checkpoints)   # the solvers stop at half the tolerance
    st = _Slots(X, y, nb, top)

    def coordinate(i):
        a = st.alpha[i]
        d = np.clip(a - (st.s[i] * st.F[i] - 1.0) / st.K[i, i], 0, C) - a
        st.alpha[i] += d
        st.F[:] += d * st.s[i] * st.K[i]

    def greedy(budget):
        k = st.k
        for _ in range(budget):
            pg = _reg_projected_gradient(st.alpha[:k], st.s[:k], st.F[:k])
            if np.abs(pg).max() < tol:
                return
            coordinate(int(np.argmax(pg * pg / np.diag(st.K)[:k])))

    greedy(cfg.bootstrap_steps)
    for p in range(nb, len(X)):
        if st.k >= top:
            break
        b = st.alpha[:st.k] @ st.s[:st.k]
        if abs(st.X[p] @ st.w() + b) >= tau:
            continue
        coordinate(st.add(p))
        greedy(_budget(cfg, st.k, checkpoints))
        st.F[:st.k] = st.K[:st.k, :st.k] @ (st.alpha[:st.k] * st.s[:st.k])
    if st.k < top:   # the pool ran out first: the final model, scored at the checkpoints not reached, is finished
        greedy(max(cfg.finish, cfg.reprocess))
    return st.pos, st.w(), st.alpha[:st.k] @ st.s[:st.k]


def _free_extremes(beta, s, F):
    """LASVM (Bordes et al. 2005): g = s - F; I_up = {beta_i < B_i}, I_low = {beta_j > A_j} with
    A = min(0, C s), B = max(0, C s). (g, max_up g, its index, min_low g, its index); +-inf where empty."""
    g = s - F
    g_up = np.where(beta < np.maximum(0, C * s), g, -np.inf)
    g_low = np.where(beta > np.minimum(0, C * s), g, np.inf)
    i, j = int(np.argmax(g_up)), int(np.argmin(g_low))
    return g, g_up[i], i, g_low[j], j


def _free_violation(beta, s, F):
    _, hi, _, lo, _ = _free_extremes(beta, s, F)
    return max(hi - lo, 0.0) if np.isfinite(hi) and np.isfinite(lo) else 0.0


def _free_bias(beta, s, F):
    _, hi, _, lo, _ = _free_extremes(beta, s, F)
    if np.isfinite(hi) and np.isfinite(lo):
        return 0.5 * (hi + lo)
    return hi if np.isfinite(hi) else (lo if np.isfinite(lo) else 0.0)


def _free_replay(X, y, nb, tau, checkpoints, cfg):
    """The free-bias curious rule (LASVM's PROCESS / REPROCESS on beta = alpha s, sum beta = 0): the
    labelled positions in order and the final w, b. A pair step (i, j) moves beta_i += lam,
    beta_j -= lam, lam = clip((g_i - g_j) / (K_ii + K_jj - 2 K_ij), 0, min(B_i - beta_i, beta_j - A_j)).
    PROCESS of the new slot l: (l, argmin_low g) if s_l > 0 else (argmax_up g, l); REPROCESS: pairs
    (i = argmax_up g, the j of I_low with g_j < g_i and the largest (g_i - g_j)^2 / (K_ii + K_jj - 2 K_ij),
    libsvm's WSS 2) while the violation >= tol, at most `_budget` (bootstrap: at most bootstrap_steps).
    F is recomputed as K (alpha s) after each label, as the learner does. b: the midpoint of the extremes; f = w.z + b. Learning stops at the last
    checkpoint."""
    assert cfg.bias == "free" and cfg.C == C
    tol, top = 0.5 * cfg.tol, max(checkpoints)   # the solvers stop at half the tolerance
    st = _Slots(X, y, nb, top)
    A, B = np.minimum(0, C * st.s), np.maximum(0, C * st.s)    # set as slots join
    beta = st.alpha * st.s                                     # kept beside alpha

    def extremes():   # `_free_extremes` on the first k slots, with the bounds at hand
        k = st.k
        g = st.s[:k] - st.F[:k]
        g_up, g_low = np.where(beta[:k] < B[:k], g, -np.inf), np.where(beta[:k] > A[:k], g, np.inf)
        i, j = int(np.argmax(g_up)), int(np.argmin(g_low))
        return g, g_up[i], i, g_low[j], j

    def bias():
        _, hi, _, lo, _ = extremes()
        if np.isfinite(hi) and np.isfinite(lo):
            return 0.5 * (hi + lo)
        return hi if np.isfinite(hi) else (lo if np.isfinite(lo) else 0.0)

    def pair(g, i, j):
        K = st.K
        room_i, room_j = B[i] - beta[i], beta[j] - A[j]
        lam = min(max((g[i] - g[j]) / (K[i, i] + K[j, j] - 2 * K[i, j]), 0.0), room_i, room_j)
        # beta_i += lam, beta_j -= lam; a box filled lands on its bound (no float residue left in the set)
        beta[i] = B[i] if lam >= room_i else beta[i] + lam
        beta[j] = A[j] if lam >= room_j else beta[j] - lam
        st.alpha[i], st.alpha[j] = beta[i] * st.s[i], beta[j] * st.s[j]
        st.F[:] += lam * (K[i] - K[j])

    def solve(budget):
        for _ in range(budget):
            g, hi, i, lo, _ = extremes()
            if not (np.isfinite(hi) and np.isfinite(lo)) or hi - lo < tol:
                return
            # libsvm's WSS 2: of the slots that may fall with g_j < g_i, the largest (g_i - g_j)^2 / curvature
            k, K = st.k, st.K
            gain = g[i] - g
            curv = np.maximum(K[i, i] + np.diag(K)[:k] - 2 * K[i, :k], 1e-12)
            ok = (beta[:k] > A[:k]) & (gain > 0)
            pair(g, i, int(np.argmax(np.where(ok, gain * gain / curv, -1.0))))

    solve(cfg.bootstrap_steps)
    for p in range(nb, len(X)):
        if st.k >= top:
            break
        if abs(st.X[p] @ st.w() + bias()) >= tau:
            continue
        l = st.add(p)
        A[l], B[l] = min(0, C * st.s[l]), max(0, C * st.s[l])
        g, hi, i, lo, j = extremes()
        if st.s[l] > 0 and np.isfinite(lo):
            pair(g, l, j)
        elif st.s[l] < 0 and np.isfinite(hi):
            pair(g, i, l)
        solve(_budget(cfg, st.k, checkpoints))
        st.F[:st.k] = st.K[:st.k, :st.k] @ (st.alpha[:st.k] * st.s[:st.k])
    if st.k < top:   # the pool ran out first: the final model, scored at the checkpoints not reached, is finished
        solve(max(cfg.finish, cfg.reprocess))
    return st.pos, st.w(), bias()


def _violation64(res, q, k, cfg):
    """Checkpoint q's KKT violation in float64 from its snapshot alpha and the first k slots' features."""
    alpha = np.asarray(res.snapshots[0, q, :k], np.float64)
    s = np.asarray(res.final.s[0, :k], np.float64)
    Z = np.asarray(res.final.Z[0, :k], np.float64)
    F = (Z @ Z.T + 1.0) @ (alpha * s)
    if cfg.bias == "free":
        return _free_violation(alpha * s, s, F)
    return np.abs(_reg_projected_gradient(alpha, s, F)).max()


# ----------------------------------------------------------------------------------------------
# The regularised bias against LinearSVC and its replay.

@pytest.mark.parametrize("tau", [math.inf, 0.5])
def test_online_model_matches_linear_svc_on_seen_samples(tau):
    svm = pytest.importorskip("sklearn.svm")
    X, y = POOLS["plain"]
    w, b, res = _fit("plain", tau, REG, REG_CKPT)
    seen = _seen(res, len(X))
    assert seen.sum() > 100
    ref = svm.LinearSVC(C=C, loss="hinge", tol=1e-6, max_iter=100_000).fit(X[seen], y[seen])
    online = np.mean((X[seen] @ np.asarray(w) + float(b) > 0) == y[seen])
    assert abs(online - ref.score(X[seen], y[seen])) <= 0.01


def test_bootstrap_converges_to_linear_svc():
    svm = pytest.importorskip("sklearn.svm")
    X, y = POOLS["low_d"]
    w, b, res = _fit("low_d", 0.0, REG, (80,), n_bootstrap=80)
    ref = svm.LinearSVC(C=C, loss="hinge", tol=1e-6, max_iter=100_000).fit(X[:80], y[:80])
    np.testing.assert_allclose(np.asarray(w), ref.coef_[0], atol=2e-2, rtol=2e-2)
    np.testing.assert_allclose(float(b), ref.intercept_[0], atol=2e-2)
    assert float(res.violation[0, 0]) < REG.tol


def test_curiosity_band_skips_confident_candidates():
    X, y = POOLS["plain"]
    _, _, res = _fit("plain", 0.5, REG, REG_CKPT)
    assert 100 < int(res.interactions[0]) < 300 and int(res.candidates[0]) == 300
    assert int(res.consumed[0, 0]) > 100  # more than one candidate per interaction
    # The same stream replayed in float64 numpy (`_replay`): the same candidates, in the same order.
    pos, w, b = _replay(X, y, NB, 0.5, REG_CKPT, REG)
    k = int(res.interactions[0])
    assert np.asarray(res.final.pos[0, :k]).tolist() == pos
    np.testing.assert_allclose(np.asarray(res.final.w[0]), w, atol=1e-4)
    np.testing.assert_allclose(float(res.final.b[0]), b, atol=1e-4)
    alpha = np.asarray(res.final.alpha[0])
    assert np.all(alpha >= 0) and np.all(alpha <= C) and np.all(alpha[k:] == 0)


@pytest.mark.parametrize("cfg, checkpoints", [(REG, REG_CKPT), (FREE, CKPT)], ids=["regularised", "free"])
def test_learning_stops_at_the_last_checkpoint_with_the_same_models(cfg, checkpoints):
    """The stream ends once the last checkpoint is learnt (its slots: the labelled samples up to it), and
    the models up to there are those of a stream that goes on: up to rounding, which the slot count L
    changes (K's products) and which picks among near-ties in the long finishing solves, to within
    their tol (seen: |w| <= 7.4e-5, |b| <= 7e-5 apart)."""
    _, _, short = _fit("plain", math.inf, cfg, checkpoints[:-1])
    _, _, full = _fit("plain", math.inf, cfg, checkpoints)
    top = checkpoints[-2]
    assert short.snapshots.shape[-1] == top and int(short.interactions[0]) == top
    assert int(short.candidates[0]) == top and int(full.candidates[0]) == 300
    w_s, b_s = weights(short)
    w_f, b_f = weights(full)
    q = len(checkpoints) - 1
    np.testing.assert_allclose(w_s[0], w_f[0, :q], atol=5e-4)
    np.testing.assert_allclose(b_s[0], b_f[0, :q], atol=5e-4)
    np.testing.assert_allclose(short.violation[0], full.violation[0, :q], atol=5e-4)
    # the first checkpoint, after the bootstrap and one finishing solve: rounding alone (seen 1e-5 apart)
    np.testing.assert_allclose(w_s[0, 0], w_f[0, 0], atol=1e-4)


# ----------------------------------------------------------------------------------------------
# The free bias against SVC and its replay.

@pytest.mark.parametrize("pool", ["plain", "uncentred"])
def test_free_bootstrap_converges_to_svc(pool):
    """The bootstrap (trained until the violation < tol) is libsvm's batch SVM on the same samples, also
    on features far from centred (all positive, a large common offset) where the bias carries it."""
    svm = pytest.importorskip("sklearn.svm")
    X, y = POOLS[pool]
    w, b, res = _fit(pool, 0.0)
    assert int(res.interactions[0]) == NB
    ref = svm.SVC(kernel="linear", C=C, tol=1e-6).fit(X[:NB].astype(np.float64), y[:NB])
    np.testing.assert_allclose(np.asarray(w), ref.coef_[0], atol=2e-3, rtol=2e-2)   # seen: <= 2.2e-4
    np.testing.assert_allclose(float(b), ref.intercept_[0], atol=1e-2)              # seen: <= 1.4e-3
    assert float(res.violation[0, 0]) < FREE.tol


@pytest.mark.parametrize("pool", ["plain", "offset"])
def test_free_curious_rule_matches_float64_replay(pool):
    """The free-bias curious rule replayed in float64 numpy (`_free_replay`): the same candidates, in the
    same order, and the same model. With a budget that every REPROCESS ends within: every unclipped
    pair step leaves g_i = g_j exactly, so a PROCESS step after which the new slot is still the most
    violating ties it with its partner, and with a small budget (4 or 20) rounding (float32 or float64,
    the slot count L) picks the next pair and the path; a converged solve does not depend on it."""
    X, y = POOLS[pool]
    w, b, res = _fit(pool, 0.7, CONVERGED)
    k = int(res.interactions[0])
    assert 100 < k < 300
    pos, w64, b64 = _free_replay(X, y, NB, 0.7, CKPT, CONVERGED)
    assert np.asarray(res.final.pos[0, :k]).tolist() == pos
    np.testing.assert_allclose(np.asarray(w), w64, atol=5e-4)                        # seen: <= 1.4e-4
    # b absorbs w . (common offset): its error is w's summed over the 200 features times 5
    np.testing.assert_allclose(float(b), b64, atol=1e-3 if pool == "plain" else 1e-2)   # seen: 1.6e-4, 3.1e-3
    f = X.astype(np.float64) @ np.asarray(w, np.float64) + float(b)
    np.testing.assert_allclose(f, X.astype(np.float64) @ w64 + b64, atol=2e-3)
    alpha = np.asarray(res.final.alpha[0])
    assert np.all(alpha >= 0) and np.all(alpha <= C) and np.all(alpha[k:] == 0)
    assert abs(float(np.sum(alpha * np.asarray(res.final.s[0])))) < 1e-4      # pair steps keep sum beta = 0


def _uncentred(n=400, n_test=2000, d=200, rank=10, noise=0.3, seed=3):
    """Un-centred features, all around a large common offset: 5 + 0.3 (a rank-10 latent factor T mixed
    into the d features + 0.5 normal noise); the label a noisy linear rule of T, ~30% positives. (With
    isotropic 0.3 normal + 5 features and a dense rule, <= 400 samples in 200 dimensions learn almost
    nothing: SVC's test accuracy there is within a few points of the majority class.)"""
    rng = np.random.default_rng(seed)
    N = n + n_test
    T = rng.normal(size=(N, rank))
    X = 5.0 + 0.3 * (T @ rng.normal(size=(rank, d)) / np.sqrt(rank) + 0.5 * rng.normal(size=(N, d)))
    score = T @ rng.normal(size=rank) / np.sqrt(rank) + noise * rng.normal(size=N)
    y = (score > np.quantile(score, 0.7)).astype(np.int32)
    X = X.astype(np.float32)
    return X[:n], y[:n], X[n:], y[n:]


UNCENTRED = {"free": FREE, "free4": learner.SVMConfig(reprocess=4, finish=0), "old": OLD}


@pytest.fixture(scope="module")
def uncentred_runs():
    """The tau = inf runs (the first k samples at interaction k) on `_uncentred`, checkpoints (100, 200,
    400), per UNCENTRED configuration: their test predictions; and those of SVC(kernel="linear") fit on
    exactly those k samples."""
    svm = pytest.importorskip("sklearn.svm")
    X, y, Xt, yt = _uncentred()
    ks = (100, 200, 400)
    refs = [svm.SVC(kernel="linear", C=C).fit(X[:k].astype(np.float64), y[:k]).predict(Xt) for k in ks]
    runs = {}
    for name, cfg in UNCENTRED.items():
        _, _, res = fit_online(X, y, n_bootstrap=NB, tau=math.inf, checkpoints=ks, cfg=cfg)
        assert np.asarray(res.final.pos[0]).tolist() == list(range(len(X)))
        assert np.asarray(res.consumed[0]).tolist() == list(ks)
        W, b = (np.asarray(v[0], np.float64) for v in weights(res))
        runs[name] = [(Xt.astype(np.float64) @ W[q] + b[q] > 0).astype(np.int32) for q in range(len(ks))]
    return yt, refs, runs


@pytest.mark.parametrize("name, agree, within", [("free", 0.97, 0.015), ("free4", 0.93, 0.02)])
def test_online_free_bias_predicts_like_svc_on_uncentred_data(uncentred_runs, name, agree, within):
    """The regime that broke the old default: features with a large common offset. The free-bias
    learner on the raw features predicts like the batch SVM of its samples at every checkpoint.
    Seen here (agreement; accuracy online / SVC): the default 1.000, 0.998, 0.998, the same accuracies
    (0.851, 0.842, 0.850). Without finishing the checkpoints and with 4 REPROCESS steps a label (the
    old budget): 0.982, 0.951, 0.967; 0.851 / 0.851, 0.856 / 0.842, 0.848 / 0.850 (other seeds and noise
    levels of `_uncentred`: agreement 0.947 to 0.988, accuracy within 1.9 points)."""
    yt, refs, runs = uncentred_runs
    for ref, pred in zip(refs, runs[name]):
        assert np.mean(ref == yt) > 0.8     # the references learnt (~70% negatives)
        assert np.mean(pred == ref) >= agree
        assert abs(np.mean(pred == yt) - np.mean(ref == yt)) <= within


def test_old_default_fails_on_uncentred_data(uncentred_runs):
    """The same stream under the old default (regularised bias, 4 REPROCESS steps, no finishing) does
    not: its bias is a weight on a constant feature 1, tiny beside the features' common offset
    (|z| ~ 70), and its model sits far from the batch SVM's. Seen here: agreement 0.735, 0.708, 0.310;
    accuracy 0.712, 0.707, 0.296 against SVC's 0.851, 0.842, 0.850. (The regularised bias with today's
    budgets, reprocess 20 and finish 5000, is hardly better: 0.791, 0.745, 0.365; its checkpoints'
    violations 1.2 to 1.9.)"""
    yt, refs, runs = uncentred_runs
    for ref, pred in zip(refs, runs["old"]):
        assert np.mean(pred == ref) < 0.85
        assert np.mean(pred == yt) < np.mean(ref == yt) - 0.05


# ----------------------------------------------------------------------------------------------
# The convergence field.

RUNS = [("plain", math.inf, FREE, CKPT), ("plain", 0.7, FREE, CKPT), ("offset", 0.7, CONVERGED, CKPT),
        ("offset", 0.7, NONE, CKPT), ("plain", 0.5, REG, REG_CKPT), ("plain", math.inf, REG, REG_CKPT)]


@pytest.mark.parametrize("run", RUNS, ids=lambda r: f"{r[0]}-{r[1]}-{r[2].bias}-{r[2].reprocess}")
def test_violation_is_the_checkpoint_models_kkt_violation(run):
    """res.violation: each checkpoint's KKT violation on the samples labelled by then, as float64 numpy
    recomputes it from the snapshot alpha and those slots' features (F = (Z Z^T + 1) alpha s)."""
    pool, tau, cfg, checkpoints = run
    _, _, res = _fit(pool, tau, cfg, checkpoints)
    count, reached = int(res.interactions[0]), np.asarray(res.reached[0])
    for q, c in enumerate(checkpoints):
        k = max(c, NB) if reached[q] else count
        assert abs(float(res.violation[0, q]) - _violation64(res, q, k, cfg)) < 1e-3, (q, c)
    # learning stops at the last checkpoint (or the pool's end, which it then holds): the final state's
    # violation, by learner.violation, is the last checkpoint's
    final = jax.tree.map(lambda v: v[0], res.final)
    assert abs(float(learner.violation(final, cfg)) - float(res.violation[0, -1])) < 1e-6


def test_budgets_bound_the_violation():
    """With a REPROCESS budget that every label's solve ends within, every checkpoint's model is
    converged (violation < tol), on centred and un-centred features. The default finishes the models it
    scores (a checkpoint's interaction, and the final model where the pool ran out first: at most `finish`
    steps), so that every checkpoint is converged too. With no budget (PROCESS only, no finishing) the
    models past the bootstrap are far from converged."""
    for pool in ("plain", "offset"):
        v = np.asarray(_fit(pool, 0.7, CONVERGED)[2].violation[0])
        assert np.all(v < CONVERGED.tol), (pool, v)
    for tau in (math.inf, 0.7):
        res = _fit("plain", tau, FREE)[2]
        v, reached = np.asarray(res.violation[0]), np.asarray(res.reached[0])
        assert np.all(v < FREE.tol), (tau, v)
        assert reached.all() if tau == math.inf else not reached.all(), (tau, reached)   # 0.7: the pool runs out
    v = np.asarray(_fit("offset", 0.7, NONE)[2].violation[0])
    assert v[0] < NONE.tol and np.all(v[2:] > 10 * NONE.tol), v   # checkpoints 10, 50: the bootstrap


# ----------------------------------------------------------------------------------------------
# Bookkeeping (default learner).

def test_tau_zero_makes_no_update_after_bootstrap():
    _, _, res = _fit("plain", 0.0)
    assert int(res.interactions[0]) == NB and int(res.candidates[0]) == 300
    np.testing.assert_array_equal(res.snapshots[0, 0], res.final.alpha[0])
    np.testing.assert_array_equal(res.snapshots[0, 1], res.final.alpha[0])
    # 51+ interactions never happen: the checkpoints hold the final model and say so.
    assert res.reached[0].tolist() == [True, True, False, False, False]
    for q in range(2, len(CKPT)):
        np.testing.assert_array_equal(res.snapshots[0, q], res.final.alpha[0])
    np.testing.assert_array_equal(res.bias[0], np.full(len(CKPT), float(res.final.b[0])))
    assert res.consumed[0].tolist() == [NB, NB, 300, 300, 300]


def test_tau_inf_interacts_with_every_candidate_and_bootstrap_counts():
    X, _ = POOLS["plain"]
    _, _, res = _fit("plain", math.inf)
    assert int(res.interactions[0]) == 300 and _seen(res, len(X)).all()
    assert res.reached.all()
    # Checkpoints at or below n_bootstrap hold the bootstrap model; after it one candidate per interaction.
    assert res.consumed[0].tolist() == [50, 50, 51, 200, 300]
    np.testing.assert_array_equal(res.snapshots[0, 0], res.snapshots[0, 1])
    assert not np.array_equal(res.snapshots[0, 1], res.snapshots[0, 2])


@pytest.mark.parametrize("bias", ["free", "regularised"])
def test_running_model_is_the_primal_of_its_dual(bias):
    """The final w equals sum alpha s z of the final slots (numpy, float64), F holds the kernel's
    decision values (Z Z^T + 1) alpha s, and b is the dual's: sum alpha s (regularised) or the midpoint
    of LASVM's extremes, with sum alpha s = 0 (free)."""
    X, _ = POOLS["plain"]
    _, _, res = _fit("plain", 0.7, FREE, CKPT) if bias == "free" else _fit("plain", 0.5, REG, REG_CKPT)
    f = jax.tree.map(lambda v: np.asarray(v[0], np.float64), res.final)
    k = int(f.count)
    assert 100 < k < 300
    sa = f.alpha[:k] * f.s[:k]
    Z = X[f.pos[:k].astype(int)].astype(np.float64)
    np.testing.assert_allclose(f.Z[:k], Z, atol=0)
    np.testing.assert_allclose(f.w, sa @ Z, atol=1e-4)
    F = (Z @ Z.T + 1.0) @ sa
    np.testing.assert_allclose(f.F[:k], F, atol=1e-3)
    if bias == "free":
        assert abs(sa.sum()) < 1e-4
        np.testing.assert_allclose(f.b, _free_bias(sa, f.s[:k], F), atol=1e-3)
    else:
        np.testing.assert_allclose(f.b, sa.sum(), atol=1e-4)


def test_lasvm_rule_queries_the_least_confident_of_its_draws():
    X, _ = POOLS["plain"]
    # Draws that cover the pool (5,000 of <= 250 unused candidates)
    cfg = learner.SVMConfig(lasvm_candidates=5000)
    _, _, res = _fit("plain", 0.5, cfg, (51, 300), rule="lasvm", key=1)
    assert int(res.interactions[0]) == 300 and int(res.candidates[0]) == 300  # every pick is an interaction
    assert _seen(res, len(X)).all()
    # The first query is the unused candidate closest to the boundary of the bootstrap model (numpy: its
    # w and b on every unused candidate).
    w0, b0, _ = _fit("plain", 0.0)
    f = X[NB:] @ np.asarray(w0, np.float64) + float(b0)
    assert int(res.final.pos[0, NB]) == NB + int(np.argmin(np.abs(f)))
