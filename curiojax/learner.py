"""Online linear SVM with the curiosity band, in the dual over a fixed pool of candidates.

Model. f(x) = w.x + b, trained on labels s = +-1 (s = 2y - 1, y = 1 traversable) for the objective of
scikit-learn's `LinearSVC(loss="hinge", C=C)`:  1/2 (|w|^2 + b^2) + C sum_i max(0, 1 - s_i f(x_i)).
The bias is regularised like a weight on a constant feature 1 (liblinear's intercept_scaling = 1).
|f(x)| = 1 is the margin, so the curiosity threshold tau is in margin units. C defaults to 1.

Dual form. With K = X X^T + 1 over the pool of candidates (X: the selected, scaled features) and
dual variables 0 <= alpha_i <= C, w = sum_i alpha_i s_i x_i, b = sum_i alpha_i s_i, and the state keeps
F = K (alpha s), the decision value of every pool sample, so a candidate's |f(x)| is a look-up and an
update costs one row of K. A coordinate step on sample i (Hsieh et al. 2008, the dual solver of
LinearSVC) sets alpha_i <- clip(alpha_i - (s_i F_i - 1) / K_ii, 0, C), the exact optimum along i.

Bootstrap: greedy coordinate steps on the bootstrap samples (the one with the largest gain
PG_i^2 / K_ii, PG the projected dual gradient) until max |PG| < tol: trained to convergence.

Online rule (LASVM's PROCESS then REPROCESS, Bordes et al. 2005, for this bias-regularised dual): at
each interaction the new sample joins the labelled set with alpha = 0 and takes one coordinate step,
then `reprocess` greedy coordinate steps go to the labelled samples that violate the optimality
conditions most. Each step costs O(pool) and keeps the dual feasible, so the model follows the batch
SVM of the samples seen so far: with more features than labelled samples (the paper's regime: 2,500
selected features, <= 500 labels) it ends on the batch SVM's training accuracy; on low-dimensional
noisy data it trails it by a few points (tests/test_learner.py). optax does not fit here: its transforms
are primal gradient steps, and plain online SGD on the primal stays several accuracy points behind the
batch SVM after one pass.

Selection rules, for each step of the stream (each consumes one candidate of the pool):
  CURIOUS: the next candidate of the ordering; interact if |f(x)| < tau (tau = inf: always; 0: never).
  RANDOM:  the next candidate of the ordering, always interact (the ordering is random; = tau = inf).
  LASVM:   of `lasvm_candidates` candidates drawn at random from the unused pool, the one with the
           smallest |f(x)| (LASVM's active selection); always interact.
Bootstrap samples count as interactions. A checkpoint c (an interaction count) keeps a copy of alpha
when the c-th interaction has been learnt; checkpoints at or below n_bootstrap hold the bootstrap
model; one never reached (the pool ran out) holds the final model and is flagged.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

CURIOUS, RANDOM, LASVM = 0, 1, 2
RULES = {"curious": CURIOUS, "random": RANDOM, "lasvm": LASVM}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Gram:
    """Kernel matrices K = X X^T + 1 of G pools and the one in use, so that many runs vmapped over
    `which` share the matrices and read one row per step instead of a copy each.

    K: (G, n, n) float32. which: () int32 in 0..G-1.
    """

    K: jax.Array
    which: jax.Array

    @classmethod
    def of(cls, X: jax.Array, precision=jax.lax.Precision.HIGHEST) -> "Gram":
        """The kernel of one pool X (n, m)."""
        K = jnp.dot(X, X.T, precision=precision) + 1.0
        return cls(K[None], jnp.zeros((), jnp.int32))

    def row(self, i: jax.Array) -> jax.Array:
        return self.K[self.which, i]

    def diag(self) -> jax.Array:
        return jnp.diagonal(self.K[self.which])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SVMState:
    """Dual state over a pool of n samples.

    alpha: (n,) float32 dual variables in [0, C]. F: (n,) float32 decision values f(x) of the pool.
    seen: (n,) bool labelled samples (bootstrap + interactions).
    """

    alpha: jax.Array
    F: jax.Array
    seen: jax.Array


@dataclasses.dataclass(frozen=True)
class SVMConfig:
    """C: hinge-loss weight (LinearSVC's C). reprocess: greedy steps after each interaction.
    tol: bootstrap stops when every |projected dual gradient| < tol (margin units).
    bootstrap_steps: cap on bootstrap coordinate steps. lasvm_candidates: candidates per LASVM pick."""

    C: float = 1.0
    reprocess: int = 4
    tol: float = 1e-3
    bootstrap_steps: int = 5000
    lasvm_candidates: int = 50


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StreamResult:
    """One run over the stream, with Q checkpoints.

    snapshots: (Q, n) float32 alpha at each checkpoint (rebuilt after the loop from the logged changes:
    the running alpha up to float rounding). reached: (Q,) bool the checkpoint's interaction
    happened (else the snapshot is the final model). consumed: (Q,) int32 candidates used by then,
    bootstrap included (final count if not reached). interactions, candidates: () int32 totals at the end.
    final: the state at the end of the stream.
    """

    snapshots: jax.Array
    reached: jax.Array
    consumed: jax.Array
    interactions: jax.Array
    candidates: jax.Array
    final: SVMState


def _coordinate_step(gram: Gram, diag: jax.Array, s: jax.Array, C: float, state: SVMState,
                     i: jax.Array, on: jax.Array) -> tuple[SVMState, jax.Array]:
    """The state after the step on sample i (no change where `on` is False), and alpha_i's change."""
    a = state.alpha[i]
    new = jnp.clip(a - (s[i] * state.F[i] - 1.0) / diag[i], 0.0, C)
    delta = jnp.where(on, new - a, 0.0)
    return dataclasses.replace(state, alpha=state.alpha.at[i].add(delta),
                               F=state.F + (delta * s[i]) * gram.row(i)), delta


def _projected_gradient(state: SVMState, s: jax.Array, C: float) -> jax.Array:
    g = s * state.F - 1.0
    pg = jnp.where(state.alpha <= 0.0, jnp.minimum(g, 0.0), jnp.where(state.alpha >= C, jnp.maximum(g, 0.0), g))
    return jnp.where(state.seen, pg, 0.0)


def _argmax(x: jax.Array) -> jax.Array:
    """jnp.argmax (first maximum) of a NaN-free (n,) vector, as a max over blocks then an argmax in the
    winning block: XLA CPU's argmax is a scalar (value, index) loop, a plain max vectorises, so under
    the stream's vmap this is ~3x faster there. Blocks divide n where they can, as padding costs a copy."""
    n = x.shape[0]
    block = next((b for b in range(128, 31, -1) if n % b == 0), 128)
    if n <= block:
        return jnp.argmax(x)
    nb = -(-n // block)
    xb = jnp.pad(x, (0, nb * block - n), constant_values=-jnp.inf) if nb * block > n else x
    xb = xb.reshape(nb, block)
    j = jnp.argmax(jnp.max(xb, axis=1))
    return j * block + jnp.argmax(xb[j])


def _greedy_step(gram, diag, s, C, state, on):
    pg = _projected_gradient(state, s, C)
    i = _argmax(pg * pg / diag)
    state, delta = _coordinate_step(gram, diag, s, C, state, i, on)
    return state, i, delta


def bootstrap(gram: Gram, y: jax.Array, n_bootstrap: jax.Array, cfg: SVMConfig) -> SVMState:
    """Train to convergence on pool samples 0..n_bootstrap-1. y: (n,) labels in {0, 1}."""
    s = 2.0 * jnp.asarray(y, jnp.float32) - 1.0
    n = s.shape[0]
    diag = gram.diag()
    state = SVMState(jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.float32), jnp.arange(n) < n_bootstrap)

    def violated(carry):
        state, step = carry
        return (jnp.max(jnp.abs(_projected_gradient(state, s, cfg.C))) >= cfg.tol) & (step < cfg.bootstrap_steps)

    def body(carry):
        state, step = carry
        return _greedy_step(gram, diag, s, cfg.C, state, jnp.bool_(True))[0], step + 1

    return jax.lax.while_loop(violated, body, (state, jnp.int32(0)))[0]


def stream(gram: Gram, y: jax.Array, boot: SVMState, n_bootstrap: jax.Array, rule: jax.Array,
           tau: jax.Array, key: jax.Array, checkpoints: tuple[int, ...], cfg: SVMConfig,
           n_steps: int | None = None, rules: frozenset = frozenset(RULES.values())) -> StreamResult:
    """Run the selection rule over pool samples n_bootstrap.. (in pool order) from the bootstrap model.

    y: (n,) labels in {0, 1}, revealed only on interaction. rule: () int32 (CURIOUS, RANDOM, LASVM).
    tau: () float32 curiosity threshold (margin units). key: PRNG key (LASVM draws). checkpoints:
    sorted interaction counts (static). n_steps: stream steps (static; default n - n_bootstrap, which
    must then be static). rules: the rule codes that may occur (static), to trace only those.
    """
    s = 2.0 * jnp.asarray(y, jnp.float32) - 1.0
    n = s.shape[0]
    n_steps = n - int(n_bootstrap) if n_steps is None else n_steps
    diag = gram.diag()
    ckpt = jnp.asarray(checkpoints, jnp.int32)
    used = jnp.arange(n) < n_bootstrap
    nb = jnp.asarray(n_bootstrap, jnp.int32)

    # The loop logs each step's coordinate changes instead of copying alpha (n,) into a checkpoint row
    # per step: under vmap that copy is a scatter costing ~O(n) per cell and step; the log costs O(1).
    def step(carry, t):
        state, used, count, n_used = carry
        p = n_bootstrap + t
        valid = p < n
        p = jnp.minimum(p, n - 1)
        if LASVM in rules:
            p_active, valid_active = _active_pick(jax.random.fold_in(key, t), used, state.F, cfg.lasvm_candidates)
            p = jnp.where(rule == LASVM, p_active, p)
            valid = jnp.where(rule == LASVM, valid_active, valid)
        interact = valid & ((rule != CURIOUS) | (jnp.abs(state.F[p]) < tau))
        used = used.at[p].set(used[p] | valid)
        state = dataclasses.replace(state, seen=state.seen.at[p].set(state.seen[p] | interact))
        state, delta = _coordinate_step(gram, diag, s, cfg.C, state, p, interact)
        changed, deltas = [p], [delta]
        for _ in range(cfg.reprocess):
            state, i, delta = _greedy_step(gram, diag, s, cfg.C, state, interact)
            changed.append(i)
            deltas.append(delta)
        # Every valid step consumes one unused candidate (stream order, or a draw from the free ones).
        count, n_used = count + interact, n_used + valid
        return (state, used, count, n_used), (jnp.stack(changed), jnp.stack(deltas), count, n_used)

    init = (boot, used, nb, nb)
    (state, used, count, n_used), (changed, deltas, count_at, used_at) = jax.lax.scan(
        step, init, jnp.arange(n_steps))
    # Checkpoint q is reached at the first step whose count is ckpt[q] (counts rise by at most 1 a step);
    # at or below n_bootstrap it is the bootstrap model (before step 0). Its snapshot is the bootstrap
    # alpha plus every change up to that step: deltas go to the first checkpoint at or after their step
    # (Q: none), then a cumulative sum over checkpoints.
    reached = ckpt <= count
    at_step = jnp.where(ckpt <= nb, -1, jnp.searchsorted(count_at, ckpt))
    first_q = jnp.searchsorted(at_step, jnp.arange(n_steps))                # (n_steps,) in 0..Q
    n_ckpt = ckpt.shape[0]
    inc = jnp.zeros((n_ckpt + 1, n), jnp.float32).at[first_q[:, None], changed].add(deltas)
    snaps = boot.alpha[None] + jnp.cumsum(inc[:n_ckpt], axis=0)
    consumed = jnp.where(ckpt <= nb, nb, used_at[jnp.clip(at_step, 0, n_steps - 1)])
    return StreamResult(
        snapshots=jnp.where(reached[:, None], snaps, state.alpha[None]),
        reached=reached,
        consumed=jnp.where(reached, consumed, n_used),
        interactions=count,
        candidates=n_used,
        final=state,
    )


def _active_pick(key, used, F, lasvm_candidates):
    """Of lasvm_candidates draws (with replacement) from the unused pool, the one with the smallest |f|."""
    free = ~used
    n_free = jnp.sum(free)
    draws = jax.random.randint(key, (lasvm_candidates,), 0, jnp.maximum(n_free, 1))
    picks = jnp.searchsorted(jnp.cumsum(free), draws + 1)
    picks = jnp.minimum(picks, used.shape[0] - 1)
    return picks[jnp.argmin(jnp.abs(F[picks]))], n_free > 0


def primal(alpha: jax.Array, y: jax.Array, X: jax.Array, precision=jax.lax.Precision.HIGHEST):
    """Primal weights of dual snapshots. alpha: (..., n); y: (n,) in {0, 1}; X: (n, m) the pool's
    features. Returns w (..., m) and b (...,): f(x) = x.w + b."""
    sa = alpha * (2.0 * jnp.asarray(y, jnp.float32) - 1.0)
    return jnp.dot(sa, X, precision=precision), sa.sum(-1)


def fit_online(X: jax.Array, y: jax.Array, n_bootstrap: int, tau: float = 0.5, rule: str = "curious",
               key: jax.Array | None = None, checkpoints: tuple[int, ...] | None = None,
               cfg: SVMConfig = SVMConfig()) -> tuple[jax.Array, jax.Array, StreamResult]:
    """One run on a pool given in stream order: X (n, m) the selected (scaled) features, y (n,) in {0, 1}.

    Returns w (m,), b () of the final model and the StreamResult (checkpoints default: n).
    """
    checkpoints = (X.shape[0],) if checkpoints is None else tuple(int(c) for c in checkpoints)
    key = jax.random.key(0) if key is None else key
    return _fit_online(jnp.asarray(X, jnp.float32), jnp.asarray(y), int(n_bootstrap), jnp.float32(tau),
                       RULES[rule], key, checkpoints, cfg)


@functools.partial(jax.jit, static_argnames=("n_bootstrap", "rule", "checkpoints", "cfg"))
def _fit_online(X, y, n_bootstrap, tau, rule, key, checkpoints, cfg):
    gram = Gram.of(X)
    boot = bootstrap(gram, y, n_bootstrap, cfg)
    res = stream(gram, y, boot, n_bootstrap, jnp.int32(rule), tau, key, checkpoints, cfg,
                 rules=frozenset({rule}))
    w, b = primal(res.final.alpha, y, X)
    return w, b, res
