"""Online linear SVM with the curiosity band, in the dual with w kept explicitly: nothing n x n.

Model. f(x) = w.z + b on the selected, scaled features z of a sample, trained on labels s = +-1
(s = 2y - 1, y = 1 traversable) for the hinge-loss objective 1/2 |w|^2 + C sum_i max(0, 1 - s_i f(x_i))
with one of two biases (`SVMConfig.bias`, `DUALS`):
  "free" (default): b unregularised, as LASVM (which the paper used), libsvm and scikit-learn's
      `SVC(kernel="linear")`. The dual keeps sum_i alpha_i s_i = 0 and moves pairs of slots (LASVM's
      direction search, the exact clipped step along beta_i += lam, beta_j -= lam, beta = alpha s); b
      lies between the extremes of the gradient g = s - F over the slots that may rise and fall (their
      midpoint). It moves to the class balance whatever the features' offset: under the equality
      constraint the dual does not change when a constant is added to every feature.
  "regularised": b penalised like a weight on a constant feature 1 (1/2 (|w|^2 + b^2), liblinear's
      intercept_scaling = 1, `LinearSVC(loss="hinge")`); single-coordinate steps (Hsieh et al. 2008),
      b = sum alpha s. With |z|^2 in the thousands its threshold barely moves off 0 (docs/design.md).
|f(x)| = 1 is the margin, so tau is in margin units.

Dual, over the labelled samples only. The state holds w (m,), b and L slots, one per labelled sample
in the order labelled: its dual variable 0 <= alpha <= C, label, F = sum_j alpha_j s_j K_ij, features
Z (L, m) and the kernel K = Z Z^T + 1 (L, L) among them (the +1 is the regularised bias's feature; it
cancels in the free dual). A step moves alpha and F (one or two rows of K, O(L)); w = Z^T (alpha s)
and b are recomputed once per label (O(L m), no rounding carried along).

Convergence is measured: `violation` is the KKT violation of a model on its labelled samples, in
margin units (free: max g over the slots that may rise minus min g over those that may fall, libsvm's
stopping gap; regularised: max |projected gradient|); 0 at the optimum. Every checkpoint's is kept
(`StreamResult.violation`) and written to results.csv.

Cost per run, n candidates, m features, L = max(n_bootstrap, last checkpoint) slots: memory
O(L (m + L)) plus one flag per candidate for LASVM's draws; time O(m) per candidate read (f = w.z + b,
computed when it arrives), O(L m) per labelled sample (its row of K, w), O(L) per step. The pool's
features are read where they lie (`Pool`: one (N, d) array shared by every run), never copied.
Learning stops once the last checkpoint's interaction is learnt: later steps change no reported model.

Bootstrap: steps on the bootstrap samples until the violation < tol (at most bootstrap_steps).
Online rule (LASVM's PROCESS then REPROCESS, Bordes et al. 2005): at each interaction the new sample
joins the labelled set with alpha = 0 and takes one step (free: with its most violating partner), then
REPROCESS steps go to the most violating slots until the violation < tol, at most `reprocess` of them
(`finish` at a checkpoint's interaction: the scored models are finished to tol, LASVM's finishing step,
and the stream goes on from them).
optax does not fit here: its transforms are primal gradient steps, and plain online SGD on the primal
stays several accuracy points behind the batch SVM.

Selection rules (each consumes candidates of the ordering):
  CURIOUS: the next candidate of the ordering; interact if |f(x)| < tau (tau = inf: always; 0: never).
  RANDOM:  the next candidate of the ordering, always interact (the ordering is random; = tau = inf).
  LASVM:   of `lasvm_candidates` candidates drawn at random from the unused pool, the one with the
           smallest |f(x)| (LASVM's active selection); always interact.
Bootstrap samples count as interactions. A checkpoint c (an interaction count) keeps the model of the
moment the c-th interaction has been learnt; checkpoints at or below n_bootstrap hold the bootstrap
model; one never reached (the pool ran out) holds the final model and is flagged.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

CURIOUS, RANDOM, LASVM = 0, 1, 2
BIASES = ("free", "regularised")
RULES = {"curious": CURIOUS, "random": RANDOM, "lasvm": LASVM}
_HI = jax.lax.Precision.HIGHEST
# The solvers stop at half the tolerance: F is updated step by step in float32, and the violation of the
# model as kept (F recomputed from alpha) must still be within tol.
_TARGET = 0.5
# Runs per group of a checkpoint's finishing steps, by platform (others: every run at once). A CPU's step
# costs its runs' work, so one run at a time is fastest there (measured: docs/design.md, "Speed"); an
# accelerator's is launch-bound, so its runs step together.
FINISH_GROUP = {"cpu": 1}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pool:
    """The candidates, shared by every run and read where they lie.

    X: (N, d) float32 features. Y: (A, N) int32 labels in {0, 1} per action. orders: (O, n) int32 the
    sample at each position of O orderings (the stream order)."""

    X: jax.Array
    Y: jax.Array
    orders: jax.Array

    @classmethod
    def of(cls, X: jax.Array, y: jax.Array) -> "Pool":
        """One action, one ordering: the samples X (n, m) with labels y (n,) in the order given."""
        return cls(jnp.asarray(X, jnp.float32), jnp.asarray(y, jnp.int32).reshape(1, -1),
                   jnp.arange(X.shape[0], dtype=jnp.int32)[None])

    @property
    def n(self) -> int:
        return self.orders.shape[1]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lane:
    """What one run reads of a Pool: ordering `o`, action `a` (() int32), the selected features idx (m,)
    int32, seen as (x - offset) / scale (each (m,) float32)."""

    o: jax.Array
    a: jax.Array
    idx: jax.Array
    offset: jax.Array
    scale: jax.Array

    @classmethod
    def whole(cls, m: int) -> "Lane":
        """Every feature of ordering 0 and action 0, as it is."""
        return cls(jnp.int32(0), jnp.int32(0), jnp.arange(m, dtype=jnp.int32), jnp.zeros(m), jnp.ones(m))

    def features(self, pool: Pool, p: jax.Array) -> jax.Array:
        """(m,) features of stream position p."""
        # One gather of m elements: slicing the (d,) row first copies all of it (8x slower under vmap).
        return (pool.X[pool.orders[self.o, p], self.idx] - self.offset) / self.scale

    def sign(self, pool: Pool, p: jax.Array) -> jax.Array:
        """() float32 label +-1 of stream position p."""
        return 2.0 * pool.Y[self.a, pool.orders[self.o, p]].astype(jnp.float32) - 1.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SVMState:
    """The model and its L slots (labelled samples in the order labelled; the first `count` in use).

    w: (m,), b: () the primal model. alpha: (L,) dual variables in [0, C]; s: (L,) labels +-1; F: (L,)
    decision values; Z: (L, m) features; K: (L, L) kernel Z Z^T + 1; pos: (L,) int32 stream positions;
    count: () int32 labelled samples."""

    w: jax.Array
    b: jax.Array
    alpha: jax.Array
    s: jax.Array
    F: jax.Array
    Z: jax.Array
    K: jax.Array
    pos: jax.Array
    count: jax.Array


@dataclasses.dataclass(frozen=True)
class SVMConfig:
    """C: hinge-loss weight. bias: "free" or "regularised" (`DUALS`). reprocess: at most this many
    REPROCESS steps after each interaction; finish: at most this many after a checkpoint's (a scored
    model). tol: the bootstrap and REPROCESS stop once the KKT violation < tol (margin units).
    bootstrap_steps: cap on bootstrap coordinate steps. lasvm_candidates: candidates per LASVM pick."""

    C: float = 1.0
    bias: str = "free"
    reprocess: int = 20
    finish: int = 5000
    tol: float = 1e-3
    bootstrap_steps: int = 5000
    lasvm_candidates: int = 50


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StreamResult:
    """R runs over the stream, Q checkpoints each (leading axis R).

    snapshots: (R, Q, L) alpha at each checkpoint; bias: (R, Q) its b; violation: (R, Q) its KKT
    violation on the samples labelled by then (margin units, `violation`). reached: (R, Q) bool the checkpoint's interaction happened
    (else the snapshot is the final model). consumed: (R, Q) int32 candidates used by then, bootstrap
    included (final count if not reached). interactions, candidates: (R,) int32 totals when learning
    stopped (the last checkpoint learnt, or the pool used up). final: the state then."""

    snapshots: jax.Array
    bias: jax.Array
    violation: jax.Array
    reached: jax.Array
    consumed: jax.Array
    interactions: jax.Array
    candidates: jax.Array
    final: SVMState


def weights(res: StreamResult) -> tuple[jax.Array, jax.Array]:
    """The checkpoints' primal models: w (R, Q, m) and b (R, Q); f(x) = z.w + b."""
    sa = res.snapshots * res.final.s[:, None, :]
    return jnp.einsum("rql,rlm->rqm", sa, res.final.Z, precision=_HI), res.bias


def slots_for(checkpoints: tuple[int, ...], n_bootstrap: int, n: int) -> int:
    """L: the slots a run needs, the labelled samples up to its last checkpoint (at most the pool)."""
    return int(min(n, max(n_bootstrap, max(checkpoints))))


# ----------------------------------------------------------------------------------------------
# The two duals, as small objects chosen once by SVMConfig.bias. Both keep alpha in [0, C] and
# F_i = sum_j alpha_j s_j K_ij (K with its +1: the decision value under the regularised bias; under the
# free bias sum alpha s = 0, so F_i = w.z_i). `violation` is the KKT violation of the labelled slots in
# margin units, `bias` the model's b, `first` the PROCESS step of a new slot l, `step` one REPROCESS
# step; the steps return (alpha, F).

def _delta(a, s, F, k, C):
    """alpha_i's change in the exact coordinate step: clip(a - (s F - 1) / K_ii, 0, C) - a."""
    return jnp.clip(a - (s * F - 1.0) / k, 0.0, C) - a


def _projected_gradient(alpha, s, F, used, C):
    g = s * F - 1.0
    pg = jnp.where(alpha <= 0.0, jnp.minimum(g, 0.0), jnp.where(alpha >= C, jnp.maximum(g, 0.0), g))
    return jnp.where(used, pg, 0.0)


def _argmax(x: jax.Array) -> jax.Array:
    """jnp.argmax (first maximum) of a NaN-free (n,) vector, as a max over blocks then an argmax in the
    winning block: XLA CPU's argmax is a scalar (value, index) loop, a plain max vectorises, so under
    vmap this is ~3x faster there. Blocks divide n where they can, as padding costs a copy."""
    n = x.shape[0]
    block = next((b for b in range(128, 31, -1) if n % b == 0), 128)
    if n <= block:
        return jnp.argmax(x)
    nb = -(-n // block)
    xb = jnp.pad(x, (0, nb * block - n), constant_values=-jnp.inf) if nb * block > n else x
    xb = xb.reshape(nb, block)
    j = jnp.argmax(jnp.max(xb, axis=1))
    return j * block + jnp.argmax(xb[j])


def _coordinate(alpha, F, K, i, s, C):
    """The coordinate step on slot i (regularised bias): (alpha, F)."""
    delta = _delta(alpha[i], s[i], F[i], K[i, i], C)
    return alpha.at[i].add(delta), F + (delta * s[i]) * K[i]


def _reg_violation(alpha, s, F, used, C):
    return jnp.max(jnp.abs(_projected_gradient(alpha, s, F, used, C)))


def _reg_bias(alpha, s, F, used, C):
    return jnp.sum(alpha * s)


def _reg_step(alpha, s, F, K, used, C):
    pg = _projected_gradient(alpha, s, F, used, C)
    return _coordinate(alpha, F, K, _argmax(pg * pg / jnp.diagonal(K)), s, C)


def _reg_first(alpha, s, F, K, used, l, C):
    return _coordinate(alpha, F, K, l, s, C)


def _may_fall(alpha, s, used, C):
    """(L,) bool the slots whose beta = alpha s may fall (beta > A = min(0, C s))."""
    return used & jnp.where(s > 0, alpha > 0, alpha < C)


def _extremes(alpha, s, F, used, C):
    """LASVM's gradient g = s - F, and the extremes that bound b: max g over the slots whose beta =
    alpha s may rise (g_up, index i) and min g over those whose beta may fall (g_low, index j); -inf /
    +inf where the set is empty."""
    g = s - F
    up = used & jnp.where(s > 0, alpha < C, alpha > 0)
    low = _may_fall(alpha, s, used, C)
    g_up, g_low = jnp.where(up, g, -jnp.inf), jnp.where(low, g, jnp.inf)
    i, j = _argmax(g_up), _argmax(-g_low)
    return g, g_up[i], i, g_low[j], j


def _free_violation(alpha, s, F, used, C):
    _, hi, _, lo, _ = _extremes(alpha, s, F, used, C)
    return jnp.where(jnp.isfinite(hi) & jnp.isfinite(lo), jnp.maximum(hi - lo, 0.0), 0.0)


def _free_bias(alpha, s, F, used, C):
    """b between the extremes (their midpoint, as LASVM; the finite one when the other set is empty)."""
    _, hi, _, lo, _ = _extremes(alpha, s, F, used, C)
    return jnp.where(jnp.isfinite(hi), jnp.where(jnp.isfinite(lo), 0.5 * (hi + lo), hi),
                     jnp.where(jnp.isfinite(lo), lo, 0.0))


def _pair(alpha, s, F, K, g, i, j, C):
    """The exact step beta_i += lam, beta_j -= lam (LASVM's direction search; sum beta stays 0), lam
    clipped to the box; (alpha, F). No step when i == j or g_i <= g_j."""
    curv = jnp.maximum(K[i, i] + K[j, j] - 2.0 * K[i, j], 1e-12)
    room_i = jnp.where(s[i] > 0, C - alpha[i], alpha[i])
    room_j = jnp.where(s[j] > 0, alpha[j], C - alpha[j])
    lam = jnp.clip((g[i] - g[j]) / curv, 0.0, jnp.minimum(room_i, room_j))
    lam = jnp.where(i == j, 0.0, lam)
    # a step that fills a box lands exactly on its bound, so that the sets of `_extremes` stay exact
    new_i = jnp.where(lam >= room_i, jnp.where(s[i] > 0, C, 0.0), alpha[i] + lam * s[i])
    new_j = jnp.where(lam >= room_j, jnp.where(s[j] > 0, 0.0, C), alpha[j] - lam * s[j])
    new_i, new_j = jnp.where(lam > 0, new_i, alpha[i]), jnp.where(lam > 0, new_j, alpha[j])
    alpha = alpha.at[i].set(new_i).at[j].set(new_j)
    return alpha, F + lam * (K[i] - K[j])


def _free_step(alpha, s, F, K, used, C):
    """REPROCESS: the most violating i that may rise, and the partner j that may fall with the largest
    second-order gain (g_i - g_j)^2 / curvature (libsvm's WSS 2, Fan, Chen & Lin 2005): far fewer steps
    to tol than the maximal violating pair once many slots are free."""
    g, _, i, _, _ = _extremes(alpha, s, F, used, C)
    low = _may_fall(alpha, s, used, C)
    gain = g[i] - g
    curv = jnp.maximum(K[i, i] + jnp.diagonal(K) - 2.0 * K[i], 1e-12)
    j = _argmax(jnp.where(low & (gain > 0), gain * gain / curv, -1.0))
    return _pair(alpha, s, F, K, g, i, j, C)


def _free_first(alpha, s, F, K, used, l, C):
    """PROCESS: the new slot l with its most violating partner (a positive rises, a negative falls)."""
    g, _, i, _, j = _extremes(alpha, s, F, used, C)
    pos = s[l] > 0
    return _pair(alpha, s, F, K, g, jnp.where(pos, l, i), jnp.where(pos, j, l), C)


@dataclasses.dataclass(frozen=True)
class _Dual:
    violation: object
    bias: object
    first: object
    step: object


DUALS = {"free": _Dual(_free_violation, _free_bias, _free_first, _free_step),
         "regularised": _Dual(_reg_violation, _reg_bias, _reg_first, _reg_step)}


# ----------------------------------------------------------------------------------------------
# One run's steps, straight-line code (vmapped over runs; the loops around them run all runs at once).

def _refresh(state: SVMState, dual: _Dual, C: float) -> SVMState:
    """w = Z^T (alpha s) and F = K (alpha s) from alpha (no rounding carried from step to step), and b
    by the dual's rule."""
    used = jnp.arange(state.alpha.shape[0]) < state.count
    sa = state.alpha * state.s
    F = jnp.where(used, jnp.dot(state.K, sa, precision=_HI), 0.0)
    return dataclasses.replace(state, w=jnp.dot(sa, state.Z, precision=_HI), F=F,
                               b=dual.bias(state.alpha, state.s, F, used, C))


def _admit(state: SVMState, z, sign, p, on) -> tuple[SVMState, jax.Array]:
    """The candidate (features z (m,), label sign, stream position p) joins slot `count` where `on`,
    alpha 0; its F from its kernel row. Returns the state and the slot."""
    l = jnp.minimum(state.count, state.alpha.shape[0] - 1)
    Z = state.Z.at[l].set(jnp.where(on, z, state.Z[l]))
    row = jnp.dot(Z, z, precision=_HI) + 1.0
    row = jnp.where(on, row, state.K[l])
    F_l = jnp.dot(state.alpha * state.s, row, precision=_HI)
    state = dataclasses.replace(
        state, Z=Z, K=state.K.at[l].set(row).at[:, l].set(row),
        s=state.s.at[l].set(jnp.where(on, sign, state.s[l])), F=state.F.at[l].set(jnp.where(on, F_l, state.F[l])),
        pos=state.pos.at[l].set(jnp.where(on, p, state.pos[l])), count=state.count + on)
    return state, l


def bootstrap(pool: Pool, lane: Lane, n_bootstrap: jax.Array, slots: int, cfg: SVMConfig) -> SVMState:
    """Train to convergence on stream positions 0..n_bootstrap-1 of the lane's ordering (the dual's
    violation < tol, at most bootstrap_steps steps); a state of `slots` slots (L >= n_bootstrap).
    Vmappable over lanes and n_bootstrap."""
    dual = DUALS[cfg.bias]
    at = jnp.arange(slots)
    used = at < n_bootstrap
    p = jnp.where(used, at, 0)
    Z = jax.vmap(lambda q: lane.features(pool, q))(p) * used[:, None]
    s = jnp.where(used, jax.vmap(lambda q: lane.sign(pool, q))(p), 0.0)
    K = jnp.dot(Z, Z.T, precision=_HI) + 1.0

    # The loop carries only alpha and F (O(L)): under vmap a while_loop selects its whole carry per step.
    def violated(carry):
        alpha, F, step = carry
        return (dual.violation(alpha, s, F, used, cfg.C) >= _TARGET * cfg.tol) & (step < cfg.bootstrap_steps)

    def body(carry):
        alpha, F, step = carry
        alpha, F = dual.step(alpha, s, F, K, used, cfg.C)
        return alpha, F, step + 1

    zero = jnp.zeros(slots, jnp.float32)
    alpha, F, _ = jax.lax.while_loop(violated, body, (zero, zero, jnp.int32(0)))
    state = SVMState(w=jnp.zeros(Z.shape[1], jnp.float32), b=jnp.float32(0), alpha=alpha, s=s, F=F, Z=Z, K=K,
                     pos=at.astype(jnp.int32), count=jnp.asarray(n_bootstrap, jnp.int32))
    return _refresh(state, dual, cfg.C)


def violation(state: SVMState, cfg: SVMConfig) -> jax.Array:
    """() the KKT violation of the state's model on its labelled slots (margin units; `DUALS`)."""
    used = jnp.arange(state.alpha.shape[0]) < state.count
    return DUALS[cfg.bias].violation(state.alpha, state.s, state.F, used, cfg.C)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Reading:
    """`stream`'s reading carry. done, n_used: (R,) whether a run has ended, the candidates it has used;
    for the O runs that read an ordering (None when none does): p (O,) its position, wait (O,) whether
    its candidate waits for a label, z (O, m) that candidate's features."""

    done: jax.Array
    n_used: jax.Array
    p: jax.Array | None
    wait: jax.Array | None
    z: jax.Array | None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Learning:
    """`stream`'s loop carry. reading: `_Reading`; state: the R runs' `SVMState`; consumed_at (R, L): the
    candidates used when each slot was labelled; snaps (R, Q, L), bias (R, Q), violation (R, Q): the
    checkpoints' models as learnt; used (A', n): the candidates each of the A' LASVM runs has drawn
    (None without LASVM runs)."""

    reading: _Reading
    state: SVMState
    consumed_at: jax.Array
    snaps: jax.Array
    bias: jax.Array
    violation: jax.Array
    used: jax.Array | None


def stream(pool: Pool, lanes: Lane, boot: SVMState, rule: tuple[int, ...], tau: jax.Array, key: jax.Array,
           checkpoints: tuple[int, ...], cfg: SVMConfig) -> StreamResult:
    """R runs of the selection rule over their orderings, each from its bootstrap model (its stream
    starts at position boot.count), all R side by side. Every array argument is batched along R.

    rule: (R,) the runs' rule codes (static: CURIOUS, RANDOM, LASVM), so that each rule's work is done
    for its own runs only. tau: (R,) float32 curiosity threshold (margin units). key: (R,) PRNG keys
    (LASVM draws). checkpoints: sorted interaction counts (static; learning stops at the last, or at L).

    The loops run the R runs together (the loop condition: any run still learning; each run masks its
    own updates row by row) rather than under vmap, whose while_loop would select the whole carry,
    O(R L m), at every step."""
    n, (R, L) = pool.n, boot.alpha.shape
    dual = DUALS[cfg.bias]
    ckpt = jnp.asarray(checkpoints, jnp.int32)
    n_q = len(checkpoints)
    top = min(max(checkpoints), L)
    nb = boot.count
    rule = np.asarray(rule, np.int32)
    active = np.flatnonzero(rule == LASVM)            # LASVM's runs pick among draws
    ordered = np.flatnonzero(rule != LASVM)           # the others read their ordering
    curious = jnp.asarray(rule[ordered] == CURIOUS)
    look = jax.vmap(Lane.features, in_axes=(0, None, 0))
    sign = jax.vmap(Lane.sign, in_axes=(0, None, 0))
    admit = jax.vmap(_admit)
    first = jax.vmap(functools.partial(dual.first, C=cfg.C))
    step = jax.vmap(functools.partial(dual.step, C=cfg.C))
    viol = jax.vmap(functools.partial(dual.violation, C=cfg.C))
    refresh = jax.vmap(lambda st: _refresh(st, dual, cfg.C))
    part = lambda tree, rows: jax.tree.map(lambda x: x[rows], tree)   # noqa: E731
    rows_r = jnp.arange(R)
    m = boot.w.shape[1]
    group_size = min(R, FINISH_GROUP.get(jax.default_backend(), R))

    lanes_o, tau_o = part(lanes, ordered), tau[ordered]

    def pick(w, b, lanes, used, keys):
        """LASVM: of lasvm_candidates draws from the unused positions, the one with the smallest |f|."""
        def one(lane, w, b, used, k):
            free = ~used
            n_free = jnp.sum(free)
            draws = jax.random.randint(k, (cfg.lasvm_candidates,), 0, jnp.maximum(n_free, 1))
            picks = jnp.minimum(jnp.searchsorted(jnp.cumsum(free), draws + 1), n - 1)
            Zq = jax.vmap(lambda q: lane.features(pool, q))(picks)
            fq = jnp.dot(Zq, w, precision=_HI) + b
            j = jnp.argmin(jnp.abs(fq))
            return picks[j], Zq[j], n_free > 0
        return jax.vmap(one)(lanes, w, b, used, keys)

    def read(state, r: _Reading) -> _Reading:
        """Every searching run of an ordering reads its next candidate: a hit waits to be labelled, a
        miss moves on, the end of the ordering ends the run."""
        done, p, wait = r.done, r.p, r.wait
        on = ~done[ordered] & ~wait & (p < n)
        zq = look(lanes_o, pool, jnp.minimum(p, n - 1))
        fq = jnp.einsum("rm,rm->r", state.w[ordered], zq, precision=_HI) + state.b[ordered]
        hit = on & (~curious | (jnp.abs(fq) < tau_o))
        p = jnp.where(on & ~hit, p + 1, p)
        ended = on & ~hit & (p >= n)
        return _Reading(done=done.at[ordered].set(done[ordered] | ended),
                        n_used=r.n_used.at[ordered].set(jnp.where(ended, n, r.n_used[ordered])),
                        p=p, wait=wait | hit, z=jnp.where(hit[:, None], zq, r.z))

    def ready(r: _Reading):
        """Whether to label now: half of the running runs wait (LASVM's always do), or none can read on."""
        live = ~r.done
        waiting = jnp.zeros(R, bool).at[active].set(live[active])
        reading = jnp.zeros((), bool)
        if ordered.size:
            waiting = waiting.at[ordered].set(r.wait)
            reading = jnp.any(live[ordered] & ~r.wait)
        return ~reading | (jnp.any(waiting) & (2 * jnp.sum(waiting) >= jnp.sum(live)))

    def steps(alpha, F, k, s, K, used, on, budget):
        """REPROCESS steps for the runs `on` (leading axis: any number of runs) until the violation <
        tol, at most `budget` each (k: the steps already taken); (alpha, F, k)."""
        def need(carry):
            alpha, F, k = carry
            return on & (viol(alpha, s, F, used) >= _TARGET * cfg.tol) & (k < budget)

        def body(carry):
            alpha, F, k = carry
            go = need(carry)
            a2, F2 = step(alpha, s, F, K, used)
            return jnp.where(go[:, None], a2, alpha), jnp.where(go[:, None], F2, F), k + go

        return jax.lax.while_loop(lambda c: jnp.any(need(c)), body, (alpha, F, k))

    def reprocess(state, alpha, F, on, budget):
        """REPROCESS steps for the runs `on` until the violation < tol, at most `budget` (R,) each; then w,
        F and b from alpha. Every run takes its first cfg.reprocess steps side by side; the runs with a
        larger budget (a checkpoint's) that still violate go on in gathered groups (`FINISH_GROUP`), so
        that on a CPU a few finishing runs do not step all R (each run's steps are the same either way)."""
        used = jnp.arange(L)[None] < state.count[:, None]
        s, K = state.s, state.K
        alpha, F, k = steps(alpha, F, jnp.zeros(R, jnp.int32), s, K, used, on, jnp.minimum(budget, cfg.reprocess))
        if max(cfg.finish, cfg.reprocess) > cfg.reprocess:
            rest = on & (k < budget) & (viol(alpha, s, F, used) >= _TARGET * cfg.tol)

            def group(carry):
                alpha, F, k, rest = carry
                idx = jnp.nonzero(rest, size=group_size, fill_value=R)[0]    # R: a padding row, dropped
                g = jnp.minimum(idx, R - 1)
                a_g, F_g, k_g = steps(alpha[g], F[g], k[g], s[g], K[g], used[g], idx < R, budget[g])
                put = lambda x, v: x.at[idx].set(v, mode="drop")                 # noqa: E731
                return put(alpha, a_g), put(F, F_g), put(k, k_g), put(rest, jnp.zeros(group_size, bool))

            alpha, F, k, _ = jax.lax.while_loop(lambda c: jnp.any(c[3]), group, (alpha, F, k, rest))
        new = refresh(dataclasses.replace(state, alpha=alpha, F=F))
        return jax.tree.map(lambda a, b: jnp.where(on.reshape((R,) + (1,) * (a.ndim - 1)), a, b), new, state)

    def solve(state, on):
        """PROCESS the new slot, then REPROCESS: at most cfg.reprocess steps, cfg.finish where the
        interaction is a checkpoint's (a scored model)."""
        used = jnp.arange(L)[None] < state.count[:, None]
        budget = jnp.where(jnp.isin(state.count, ckpt), max(cfg.finish, cfg.reprocess), cfg.reprocess)
        alpha, F = first(state.alpha, state.s, state.F, state.K, used, state.count - 1)
        alpha, F = jnp.where(on[:, None], alpha, state.alpha), jnp.where(on[:, None], F, state.F)
        return reprocess(state, alpha, F, on, budget)

    def learn(c: _Learning) -> _Learning:
        """Every waiting run labels its candidate (LASVM's pick theirs now), in one batched step."""
        r, state, used = c.reading, c.state, c.used
        done = r.done
        z, p, on, n_used = jnp.zeros((R, m), jnp.float32), jnp.zeros(R, jnp.int32), jnp.zeros(R, bool), r.n_used
        if ordered.size:
            z, p = z.at[ordered].set(r.z), p.at[ordered].set(r.p)
            on = on.at[ordered].set(r.wait)
            n_used = n_used.at[ordered].set(jnp.where(r.wait, r.p + 1, n_used[ordered]))
        if active.size:
            live = ~done[active]
            # a run's t-th draw from its own key: independent of when the other runs label
            keys = jax.vmap(jax.random.fold_in)(key[active], state.count[active] - nb[active])
            q, zq, ok = pick(state.w[active], state.b[active], part(lanes, active), used, keys)
            take = live & ok
            z, p = z.at[active].set(zq), p.at[active].set(q)
            on = on.at[active].set(take)
            n_used = n_used.at[active].add(take)
            done = done.at[active].set(done[active] | (live & ~ok))
            rows = jnp.arange(active.size)
            used = used.at[rows, q].set(used[rows, q] | take)
        state, slot = admit(state, z, sign(lanes, pool, jnp.minimum(p, n - 1)), p, on)
        state = solve(state, on)
        # the model of a checkpoint's interaction, kept as it is learnt
        q = jnp.minimum(jnp.searchsorted(ckpt, state.count), n_q - 1)
        hit = on & (ckpt[q] == state.count)
        v = viol(state.alpha, state.s, state.F, jnp.arange(L)[None] < state.count[:, None])
        done = done | (state.count >= top)
        r = dataclasses.replace(r, n_used=n_used, done=done)
        if ordered.size:   # a run whose ordering ends with its candidate ends with it
            q_o = jnp.where(r.wait, r.p + 1, r.p)
            r = dataclasses.replace(r, p=q_o, wait=jnp.zeros_like(r.wait),
                                    done=done.at[ordered].set(done[ordered] | (q_o >= n)))
        return _Learning(
            reading=r, state=state, used=used,
            snaps=c.snaps.at[rows_r, q].set(jnp.where(hit[:, None], state.alpha, c.snaps[rows_r, q])),
            bias=c.bias.at[rows_r, q].set(jnp.where(hit, state.b, c.bias[rows_r, q])),
            violation=c.violation.at[rows_r, q].set(jnp.where(hit, v, c.violation[rows_r, q])),
            consumed_at=c.consumed_at.at[rows_r, slot].set(jnp.where(on, n_used, c.consumed_at[rows_r, slot])))

    # Runs do not wait on each other to read: each reads on while its candidate is unlabelled (the inner
    # loop, whose carry holds no slots), and the labelling, the costly step batched over all runs, comes
    # once `ready`. A run's own sequence of steps does not depend on the others.
    def body(c: _Learning) -> _Learning:
        if ordered.size:
            state = c.state
            c = dataclasses.replace(c, reading=jax.lax.while_loop(lambda r: ~ready(r), lambda r: read(state, r),
                                                                  c.reading))
        return learn(c)

    boot_violation = viol(boot.alpha, boot.s, boot.F, jnp.arange(L)[None] < nb[:, None])
    o = ordered.size > 0
    init = _Learning(
        reading=_Reading(done=nb >= top, n_used=nb, p=nb[ordered] if o else None,
                         wait=jnp.zeros(ordered.size, bool) if o else None,
                         z=jnp.zeros((ordered.size, m), jnp.float32) if o else None),
        state=boot, consumed_at=jnp.zeros((R, L), jnp.int32),
        snaps=jnp.broadcast_to(boot.alpha[:, None], (R, n_q, L)), bias=jnp.broadcast_to(boot.b[:, None], (R, n_q)),
        violation=jnp.broadcast_to(boot_violation[:, None], (R, n_q)),
        used=jnp.arange(n)[None] < nb[active][:, None] if active.size else None)
    out = jax.lax.while_loop(lambda c: jnp.any(~c.reading.done), body, init)
    # A run whose pool ran out before its last checkpoint: its final model, scored there, is finished too.
    final, count = out.state, out.state.count
    short = count < top
    final = reprocess(final, final.alpha, final.F, short, jnp.full(R, max(cfg.finish, cfg.reprocess)))
    final_violation = viol(final.alpha, final.s, final.F, jnp.arange(L)[None] < count[:, None])
    reached = ckpt[None] <= count[:, None]
    at_ckpt = jnp.take_along_axis(out.consumed_at, jnp.clip(ckpt - 1, 0, L - 1)[None].repeat(R, 0), axis=1)
    consumed = jnp.where(ckpt[None] <= nb[:, None], nb[:, None], at_ckpt)
    return StreamResult(snapshots=jnp.where(reached[..., None], out.snaps, final.alpha[:, None]),
                        bias=jnp.where(reached, out.bias, final.b[:, None]),
                        violation=jnp.where(reached, out.violation, final_violation[:, None]), reached=reached,
                        consumed=jnp.where(reached, consumed, out.reading.n_used[:, None]), interactions=count,
                        candidates=out.reading.n_used, final=final)


def fit_online(X: jax.Array, y: jax.Array, n_bootstrap: int, tau: float = 0.5, rule: str = "curious",
               key: jax.Array | None = None, checkpoints: tuple[int, ...] | None = None,
               cfg: SVMConfig = SVMConfig()) -> tuple[jax.Array, jax.Array, StreamResult]:
    """One run on a pool given in stream order: X (n, m) the selected (scaled) features, y (n,) in {0, 1}.

    Returns w (m,), b () of the final model and the StreamResult with R = 1 (checkpoints default: n;
    learning stops at the last)."""
    n = X.shape[0]
    checkpoints = (n,) if checkpoints is None else tuple(int(c) for c in checkpoints)
    key = jax.random.key(0) if key is None else key
    return _fit_online(jnp.asarray(X, jnp.float32), jnp.asarray(y), int(n_bootstrap), jnp.float32(tau),
                       RULES[rule], key, checkpoints, cfg)


@functools.partial(jax.jit, static_argnames=("n_bootstrap", "rule", "checkpoints", "cfg"))
def _fit_online(X, y, n_bootstrap, tau, rule, key, checkpoints, cfg):
    pool, lane = Pool.of(X, y), Lane.whole(X.shape[1])
    boot = bootstrap(pool, lane, n_bootstrap, slots_for(checkpoints, n_bootstrap, X.shape[0]), cfg)
    one = lambda x: jnp.asarray(x)[None]   # noqa: E731
    res = stream(pool, jax.tree.map(one, lane), jax.tree.map(one, boot), (rule,), one(tau), key[None],
                 checkpoints, cfg)
    return res.final.w[0], res.final.b[0], res
