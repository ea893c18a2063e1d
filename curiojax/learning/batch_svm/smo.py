"""The free bias, `fit_free`: min_{w,b} 1/2 |w|^2 + C sum_i max(0, 1 - s_i (w.z_i + b)). The bias is not
shrunk, so unlike `fit`'s this solution does not depend on a common offset of the features (on Z + c,
w is the same and b absorbs -w.c). Dual, in LASVM's notation beta_i = alpha_i s_i:

    max_beta  sum_i s_i beta_i - 1/2 |sum_i beta_i z_i|^2  s.t.  sum_i beta_i = 0,  A_i <= beta_i <= B_i,

A_i = min(0, C s_i), B_i = max(0, C s_i); w = Z^T beta and the gradient g = s - Z w. At the optimum
max{g_i : beta_i < B_i} <= b <= min{g_j : beta_j > A_j}: the gap, the first minus the second clipped at
0 (0 where a set is empty), is the stopping criterion (libsvm's eps, margin units). b is libsvm's: the
mean g over the free SVs (A_i < beta_i < B_i), else the middle of the two extremes.

Algorithm (decomposition, as SVMlight and ThunderSVM). Each outer iteration takes a working set B of q
samples, the q/2 of largest g with beta < B and the q/2 of smallest g among the others with beta > A
(topped up with other samples where a side has too few; q ~ 2 sqrt(n), a power of 2 up to 512:
`_half_set`); builds K_BB = Z_B Z_B^T (q x q); solves the
q-sample subproblem by SMO (the maximal violating pair of the set, the exact step beta_i += lam,
beta_j -= lam along curvature K_ii + K_jj - 2 K_ij, clipped to the box, until the set's gap <= tol / 10
or 4 q steps); then w += Z_B^T dbeta_B and g = s - Z w (one matvec). Every `_REFRESH` outer iterations,
and before stopping, w = Z^T beta is recomputed from beta, so the returned gap, converged (gap <= tol)
and b are those of the returned (w, beta), free of the running updates' rounding. An outer iteration
costs O(n m + q^2 m), memory O(n m) for Z plus O(n + q m + q^2); `max_passes` counts outer iterations.
The solver is deterministic (`key` is unused). Plain jax.vmap batches it: its loops run while any
problem runs, the finished ones masked. Measured on 2 busy CPU cores, tol = 1e-3: n = 3000, m = 2500
standardised features, 590-670 outer iterations in 2.4-3.1 s (`fit`: 112 passes, 1 s), 7 problems
vmapped with their own Z 20 s, about as long as one after the other; on raw features of mixed scales
(tests/test_sweep.py's ceiling, n = 600, m = 15) 207 outer iterations where `fit` needs 6101 passes.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from curiojax.learning.batch_svm.dcd import BatchFit, _HI


_REFRESH = 16      # outer iterations between recomputations w = Z^T beta
_SMO_STEPS = 4     # cap on pair steps per subproblem, per working-set sample
_TAU = 1e-12       # libsvm's TAU: the curvature floor of a pair step


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Free:
    """`fit_free`'s loop carry: beta (n,) dual variables; w (m,) = Z^T beta (running updates between
    refreshes); g (n,) = s - Z w the gradients; gap () the free-bias gap at (beta, g); passes () int32
    outer iterations made; k () int32 outer iterations since the last refresh."""

    beta: jax.Array
    w: jax.Array
    g: jax.Array
    gap: jax.Array
    passes: jax.Array
    k: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Sub:
    """The SMO subproblem's loop carry: beta (q,), g (q,) its gradients, steps () int32, go () bool."""

    beta: jax.Array
    g: jax.Array
    steps: jax.Array
    go: jax.Array


def _half_set(n: int) -> int:
    """q / 2 for n samples: the power of 2 nearest sqrt(n), at most 256 and n / 2. An outer
    iteration costs O(n m) (the gradients) plus O(q^2 m) (the working set's kernel) and the iterations
    to a given gap go as 1 / q, so the total is least near q ~ sqrt(n) (measured on CPU at n = 3000,
    m = 2500: q = 128 as fast as 64 for one problem, 20 s against 24-29 s for 7 vmapped with their own
    Z, and faster than 256)."""
    return max(1, min(2 ** round(math.log2(math.sqrt(n))), 256, n // 2))


def _extremes(g, beta, lo, hi):
    """max g over beta < hi and min g over beta > lo (-inf / +inf where the set is empty)."""
    return jnp.max(jnp.where(beta < hi, g, -jnp.inf)), jnp.min(jnp.where(beta > lo, g, jnp.inf))


def _gap(g, beta, lo, hi):
    g_up, g_low = _extremes(g, beta, lo, hi)
    return jnp.maximum(g_up - g_low, 0.0)  # an empty set gives -inf: clipped to 0


def _smo(K, g, beta, lo, hi, eps):
    """Maximal-violating-pair SMO on one working set: K (q, q) its kernel, g, beta, lo, hi (q,).
    Stops when the set's own gap <= eps or after _SMO_STEPS * q steps; returns the new beta (q,)."""
    diag = jnp.diagonal(K)

    def step(c: _Sub) -> _Sub:
        up, low = jnp.where(c.beta < hi, c.g, -jnp.inf), jnp.where(c.beta > lo, c.g, jnp.inf)
        i, j = jnp.argmax(up), jnp.argmin(low)
        go = c.go & (up[i] - low[j] > eps)
        curv = jnp.maximum(diag[i] + diag[j] - 2.0 * K[i, j], _TAU)
        room_i, room_j = hi[i] - c.beta[i], c.beta[j] - lo[j]
        lam = jnp.where(go, jnp.minimum((up[i] - low[j]) / curv, jnp.minimum(room_i, room_j)), 0.0)
        # a step that fills a box lands exactly on its bound, so that the sets above stay exact
        b_i = jnp.where(lam >= room_i, hi[i], c.beta[i] + lam)
        b_j = jnp.where(lam >= room_j, lo[j], c.beta[j] - lam)
        beta = c.beta.at[i].set(jnp.where(go, b_i, c.beta[i])).at[j].set(jnp.where(go, b_j, c.beta[j]))
        return _Sub(beta=beta, g=c.g - lam * (K[:, i] - K[:, j]), steps=c.steps + go, go=go)

    c = _Sub(beta=beta, g=g, steps=jnp.int32(0), go=jnp.array(True))
    cap = _SMO_STEPS * K.shape[0]
    return jax.lax.while_loop(lambda c: c.go & (c.steps < cap), step, c).beta


@jax.jit
def fit_free(Z: jax.Array, y: jax.Array, C: float, tol: float, max_passes: int, key: jax.Array) -> BatchFit:
    """Trains the free-bias hinge-loss linear SVM (SVC(kernel="linear")) of the module docstring.

    Z (n, m) float32 features; y (n,) labels in {0, 1}; C > 0 the loss weight; tol the stopping
    tolerance on the free-bias gap (libsvm's eps, margin units); max_passes the most outer iterations
    (each O(n m + q^2 m)); key unused (the solver is deterministic; kept for `fit`'s signature).
    Returns a BatchFit: alpha = |beta|, passes the outer iterations made, gap the free-bias gap at the
    returned solution, converged gap <= tol there. C, tol and max_passes may be traced; vmappable over
    every argument.
    """
    del key
    Z = jnp.asarray(Z, jnp.float32)
    s = 2.0 * jnp.asarray(y, jnp.float32) - 1.0
    C, tol = jnp.asarray(C, jnp.float32), jnp.asarray(tol, jnp.float32)
    lo, hi = jnp.minimum(0.0, C * s), jnp.maximum(0.0, C * s)
    n = Z.shape[0]
    h = _half_set(n)

    def running(st: _Free):
        return (st.gap > tol) & (st.passes < max_passes)

    def iteration(st: _Free) -> _Free:
        # Where a side has fewer than q/2 candidates, top_k fills up with others (members that cannot
        # move that way, harmless); the second side's fillers rank above the first side's picks, so
        # that no sample enters twice (a duplicate's two copies would move apart).
        i_up = jax.lax.top_k(jnp.where(st.beta < hi, st.g, -jnp.inf), h)[1]
        taken = jnp.zeros(n, bool).at[i_up].set(True)
        low = jnp.where(taken, -jnp.inf, jnp.where(st.beta > lo, -st.g, -jnp.finfo(jnp.float32).max))
        idx = jnp.concatenate([i_up, jax.lax.top_k(low, h)[1]])
        ZB = Z[idx]
        # centred rows: the pair steps see only K_ii + K_jj - 2 K_ij and K_ki - K_kj up to a shift common
        # to all k, which centring leaves alone, while it spares float32 the cancellation of a large offset
        ZB0 = ZB - jnp.mean(ZB, axis=0)
        K = jnp.dot(ZB0, ZB0.T, precision=_HI)
        b_old = st.beta[idx]
        b_new = _smo(K, st.g[idx], b_old, lo[idx], hi[idx], 0.1 * tol)
        w = st.w + jnp.dot(b_new - b_old, ZB, precision=_HI)
        beta = st.beta.at[idx].set(b_new)
        g = s - jnp.dot(Z, w, precision=_HI)
        return _Free(beta=beta, w=w, g=g, gap=_gap(g, beta, lo, hi), passes=st.passes + 1, k=st.k + 1)

    def refresh(beta, passes):
        w = jnp.dot(beta, Z, precision=_HI)
        g = s - jnp.dot(Z, w, precision=_HI)
        return _Free(beta=beta, w=w, g=g, gap=_gap(g, beta, lo, hi), passes=passes, k=jnp.int32(0))

    def period(st: _Free) -> _Free:
        st = jax.lax.while_loop(lambda st: running(st) & (st.k < _REFRESH), iteration, st)
        return refresh(st.beta, st.passes)

    st = refresh(jnp.zeros(n, jnp.float32), jnp.int32(0))
    st = jax.lax.while_loop(running, period, st)
    g_up, g_low = _extremes(st.g, st.beta, lo, hi)
    free = (st.beta > lo) & (st.beta < hi)
    # libsvm's bias: the mean gradient over the free SVs; without any, the middle of [g_up, g_low]
    # (the finite end where one set is empty)
    mid = jnp.where(jnp.isfinite(g_up), jnp.where(jnp.isfinite(g_low), 0.5 * (g_up + g_low), g_up), g_low)
    b = jnp.where(jnp.any(free), jnp.sum(jnp.where(free, st.g, 0.0)) / jnp.maximum(jnp.sum(free), 1), mid)
    return BatchFit(w=st.w, b=b, alpha=jnp.abs(st.beta), converged=st.gap <= tol, passes=st.passes,
                    gap=st.gap)
