"""Online linear SVM with the curiosity band, in the dual with w kept explicitly: nothing n x n.

Model. f(x) = w.z + b on the selected, scaled features z of a sample, trained on labels s = +-1
(s = 2y - 1, y = 1 traversable) for the objective of scikit-learn's `LinearSVC(loss="hinge", C=C)`:
1/2 (|w|^2 + b^2) + C sum_i max(0, 1 - s_i f(x_i)). The bias is regularised like a weight on a constant
feature 1 (liblinear's intercept_scaling = 1). |f(x)| = 1 is the margin, so tau is in margin units.

Dual, over the labelled samples only. The state holds w (m,), b and L slots, one per labelled sample
in the order labelled: its dual variable 0 <= alpha <= C, label, decision value F, features Z (L, m) and
the kernel K = Z Z^T + 1 (L, L) among them; w = sum alpha s z, b = sum alpha s. A coordinate step on
slot i (Hsieh et al. 2008, the dual solver of LinearSVC) sets alpha_i <- clip(alpha_i - (s_i F_i - 1) /
K_ii, 0, C), the exact optimum along i, and moves w (O(m)) and F (O(L), one row of K).

Cost per run, n candidates, m features, L = max(n_bootstrap, last checkpoint) slots: memory
O(L (m + L)) plus one flag per candidate for LASVM's draws; time O(m) per candidate read (f = w.z + b,
computed when it arrives), O(L m) per labelled sample (its row of K), O(L + m) per coordinate step. The
pool's features are read where they lie (`Pool`: one (N, d) array shared by every run), never copied.
Learning stops once the last checkpoint's interaction is learnt: later steps change no reported model.

Bootstrap: greedy coordinate steps on the bootstrap samples (the one with the largest gain
PG_i^2 / K_ii, PG the projected dual gradient) until max |PG| < tol: trained to convergence.

Online rule (LASVM's PROCESS then REPROCESS, Bordes et al. 2005, for this bias-regularised dual): at
each interaction the new sample joins the labelled set with alpha = 0 and takes one coordinate step,
then `reprocess` greedy coordinate steps go to the labelled samples that violate the optimality
conditions most. With more features than labelled samples (the paper's regime: 2,500 selected
features, <= 500 labels) it ends on the batch SVM's training accuracy; on low-dimensional noisy data it
trails it by a few points (tests/test_learner.py). optax does not fit here: its transforms are primal
gradient steps, and plain online SGD on the primal stays several accuracy points behind the batch SVM.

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
RULES = {"curious": CURIOUS, "random": RANDOM, "lasvm": LASVM}
_HI = jax.lax.Precision.HIGHEST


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
    """R runs over the stream, Q checkpoints each (leading axis R).

    snapshots: (R, Q, L) alpha at each checkpoint (rebuilt from the logged coordinate changes: the
    running alpha up to float rounding). reached: (R, Q) bool the checkpoint's interaction happened
    (else the snapshot is the final model). consumed: (R, Q) int32 candidates used by then, bootstrap
    included (final count if not reached). interactions, candidates: (R,) int32 totals when learning
    stopped (the last checkpoint learnt, or the pool used up). final: the state then."""

    snapshots: jax.Array
    reached: jax.Array
    consumed: jax.Array
    interactions: jax.Array
    candidates: jax.Array
    final: SVMState


def weights(res: StreamResult) -> tuple[jax.Array, jax.Array]:
    """The checkpoints' primal models: w (R, Q, m) and b (R, Q); f(x) = z.w + b."""
    sa = res.snapshots * res.final.s[:, None, :]
    return jnp.einsum("rql,rlm->rqm", sa, res.final.Z, precision=_HI), sa.sum(-1)


def slots_for(checkpoints: tuple[int, ...], n_bootstrap: int, n: int) -> int:
    """L: the slots a run needs, the labelled samples up to its last checkpoint (at most the pool)."""
    return int(min(n, max(n_bootstrap, max(checkpoints))))


# ----------------------------------------------------------------------------------------------
# One run's steps, straight-line code (vmapped over runs; the loops around them run all runs at once).

def _delta(a, s, F, k, C):
    """alpha_i's change in the exact coordinate step: clip(a - (s F - 1) / K_ii, 0, C) - a."""
    return jnp.clip(a - (s * F - 1.0) / k, 0.0, C) - a


def _coordinate_step(state: SVMState, C: float, i: jax.Array, on: jax.Array) -> tuple[SVMState, jax.Array]:
    """The state after the step on slot i (no change where `on` is False), and alpha_i's change."""
    si = state.s[i]
    delta = jnp.where(on, _delta(state.alpha[i], si, state.F[i], state.K[i, i], C), 0.0)
    ds = delta * si
    return dataclasses.replace(state, alpha=state.alpha.at[i].add(delta), F=state.F + ds * state.K[i],
                               w=state.w + ds * state.Z[i], b=state.b + ds), delta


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


def _greedy_step(state: SVMState, C: float, on: jax.Array) -> tuple[SVMState, jax.Array, jax.Array]:
    used = jnp.arange(state.alpha.shape[0]) < state.count
    pg = _projected_gradient(state.alpha, state.s, state.F, used, C)
    i = _argmax(pg * pg / jnp.diagonal(state.K))
    state, delta = _coordinate_step(state, C, i, on)
    return state, i, delta


def _label(state: SVMState, z, f, sign, p, on, C: float, reprocess: int):
    """The candidate (features z (m,), decision f, label sign, stream position p) joins slot `count`
    (where `on`), then PROCESS and REPROCESS steps. Returns the state, the slots stepped and their
    alpha changes ((1 + reprocess,) each)."""
    l = jnp.minimum(state.count, state.alpha.shape[0] - 1)
    Z = state.Z.at[l].set(jnp.where(on, z, state.Z[l]))
    row = jnp.dot(Z, z, precision=_HI) + 1.0
    row = jnp.where(on, row, state.K[l])
    state = dataclasses.replace(
        state, Z=Z, K=state.K.at[l].set(row).at[:, l].set(row),
        s=state.s.at[l].set(jnp.where(on, sign, state.s[l])), F=state.F.at[l].set(jnp.where(on, f, state.F[l])),
        pos=state.pos.at[l].set(jnp.where(on, p, state.pos[l])), count=state.count + on)
    state, delta = _coordinate_step(state, C, l, on)
    changed, deltas = [l], [delta]
    for _ in range(reprocess):
        state, i, delta = _greedy_step(state, C, on)
        changed.append(i)
        deltas.append(delta)
    return state, jnp.stack(changed), jnp.stack(deltas)


def bootstrap(pool: Pool, lane: Lane, n_bootstrap: jax.Array, slots: int, cfg: SVMConfig) -> SVMState:
    """Train to convergence on stream positions 0..n_bootstrap-1 of the lane's ordering; a state of
    `slots` slots (L >= n_bootstrap). Vmappable over lanes and n_bootstrap."""
    at = jnp.arange(slots)
    used = at < n_bootstrap
    p = jnp.where(used, at, 0)
    Z = jax.vmap(lambda q: lane.features(pool, q))(p) * used[:, None]
    s = jnp.where(used, jax.vmap(lambda q: lane.sign(pool, q))(p), 0.0)
    K = jnp.dot(Z, Z.T, precision=_HI) + 1.0
    diag = jnp.diagonal(K)

    # The loop carries only alpha and F (O(L)): under vmap a while_loop selects its whole carry per step.
    def violated(carry):
        alpha, F, step = carry
        pg = _projected_gradient(alpha, s, F, used, cfg.C)
        return (jnp.max(jnp.abs(pg)) >= cfg.tol) & (step < cfg.bootstrap_steps)

    def body(carry):
        alpha, F, step = carry
        pg = _projected_gradient(alpha, s, F, used, cfg.C)
        i = _argmax(pg * pg / diag)
        delta = _delta(alpha[i], s[i], F[i], diag[i], cfg.C)
        return alpha.at[i].add(delta), F + (delta * s[i]) * K[i], step + 1

    zero = jnp.zeros(slots, jnp.float32)
    alpha, F, _ = jax.lax.while_loop(violated, body, (zero, zero, jnp.int32(0)))
    sa = alpha * s
    return SVMState(w=jnp.dot(sa, Z, precision=_HI), b=sa.sum(), alpha=alpha, s=s, F=F, Z=Z, K=K,
                    pos=at.astype(jnp.int32), count=jnp.asarray(n_bootstrap, jnp.int32))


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
    ckpt = jnp.asarray(checkpoints, jnp.int32)
    top = min(max(checkpoints), L)
    nb = boot.count
    rule = np.asarray(rule, np.int32)
    active = np.flatnonzero(rule == LASVM)            # LASVM's runs pick among draws
    ordered = np.flatnonzero(rule != LASVM)           # the others read their ordering
    curious = jnp.asarray(rule[ordered] == CURIOUS)
    look = jax.vmap(Lane.features, in_axes=(0, None, 0))
    sign = jax.vmap(Lane.sign, in_axes=(0, None, 0))
    label = jax.vmap(functools.partial(_label, C=cfg.C, reprocess=cfg.reprocess))
    part = lambda tree, rows: jax.tree.map(lambda x: x[rows], tree)   # noqa: E731
    m = boot.w.shape[1]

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
            return picks[j], Zq[j], fq[j], n_free > 0
        return jax.vmap(one)(lanes, w, b, used, keys)

    def read(state, c):
        """Every searching run of an ordering reads its next candidate: a hit waits to be labelled, a
        miss moves on, the end of the ordering ends the run."""
        done, p, wait = c["done"], c["p"], c["wait"]
        on = ~done[ordered] & ~wait & (p < n)
        zq = look(lanes_o, pool, jnp.minimum(p, n - 1))
        fq = jnp.einsum("rm,rm->r", state.w[ordered], zq, precision=_HI) + state.b[ordered]
        hit = on & (~curious | (jnp.abs(fq) < tau_o))
        p = jnp.where(on & ~hit, p + 1, p)
        ended = on & ~hit & (p >= n)
        return dict(c, p=p, wait=wait | hit, z=jnp.where(hit[:, None], zq, c["z"]), f=jnp.where(hit, fq, c["f"]),
                    done=done.at[ordered].set(done[ordered] | ended),
                    n_used=c["n_used"].at[ordered].set(jnp.where(ended, n, c["n_used"][ordered])))

    def ready(c):
        """Whether to label now: half of the running runs wait (LASVM's always do), or none can read on."""
        live = ~c["done"]
        waiting = jnp.zeros(R, bool).at[active].set(live[active])
        reading = jnp.zeros((), bool)
        if ordered.size:
            waiting = waiting.at[ordered].set(c["wait"])
            reading = jnp.any(live[ordered] & ~c["wait"])
        return ~reading | (jnp.any(waiting) & (2 * jnp.sum(waiting) >= jnp.sum(live)))

    def learn(c):
        """Every waiting run labels its candidate (LASVM's pick theirs now), in one batched step."""
        state, done = c["state"], c["done"]
        z, f = jnp.zeros((R, m), jnp.float32), jnp.zeros(R, jnp.float32)
        p, on, n_used = jnp.zeros(R, jnp.int32), jnp.zeros(R, bool), c["n_used"]
        if ordered.size:
            z, f, p = z.at[ordered].set(c["z"]), f.at[ordered].set(c["f"]), p.at[ordered].set(c["p"])
            on = on.at[ordered].set(c["wait"])
            n_used = n_used.at[ordered].set(jnp.where(c["wait"], c["p"] + 1, n_used[ordered]))
        if active.size:
            live = ~done[active]
            # a run's t-th draw from its own key: independent of when the other runs label
            keys = jax.vmap(jax.random.fold_in)(key[active], state.count[active] - nb[active])
            q, zq, fq, ok = pick(state.w[active], state.b[active], part(lanes, active), c["used"], keys)
            take = live & ok
            z, f, p = z.at[active].set(zq), f.at[active].set(fq), p.at[active].set(q)
            on = on.at[active].set(take)
            n_used = n_used.at[active].add(take)
            done = done.at[active].set(done[active] | (live & ~ok))
            rows = jnp.arange(active.size)
            c = dict(c, used=c["used"].at[rows, q].set(c["used"][rows, q] | take))
        slot = jnp.minimum(state.count, L - 1)
        state, changed, deltas = label(state, z, f, sign(lanes, pool, jnp.minimum(p, n - 1)), p, on)
        r = jnp.arange(R)
        log = dict(changed=c["changed"].at[r, slot].set(jnp.where(on[:, None], changed, c["changed"][r, slot])),
                   deltas=c["deltas"].at[r, slot].set(jnp.where(on[:, None], deltas, c["deltas"][r, slot])),
                   consumed_at=c["consumed_at"].at[r, slot].set(jnp.where(on, n_used, c["consumed_at"][r, slot])))
        c = dict(c, **log, state=state, n_used=n_used, done=done | (state.count >= top))
        if ordered.size:   # a run whose ordering ends with its candidate ends with it
            q = jnp.where(c["wait"], c["p"] + 1, c["p"])
            c = dict(c, p=q, wait=jnp.zeros_like(c["wait"]), done=c["done"].at[ordered].set(c["done"][ordered] | (q >= n)))
        return c

    def going(c):
        return jnp.any(~c["done"])

    # Runs do not wait on each other to read: each reads on while its candidate is unlabelled (the inner
    # loop, whose carry holds no slots), and the labelling, the costly step batched over all runs, comes
    # once `ready`. A run's own sequence of steps does not depend on the others.
    keys_read = ("done", "n_used", "p", "wait", "z", "f")

    def body(c):
        if ordered.size:
            state = c["state"]
            sub = jax.lax.while_loop(lambda rc: ~ready(rc), lambda rc: read(state, rc), {k: c[k] for k in keys_read})
            c = dict(c, **sub)
        return learn(c)

    init = dict(state=boot, n_used=nb, done=nb >= top,
                changed=jnp.zeros((R, L, 1 + cfg.reprocess), jnp.int32),
                deltas=jnp.zeros((R, L, 1 + cfg.reprocess), jnp.float32), consumed_at=jnp.zeros((R, L), jnp.int32))
    if ordered.size:
        init.update(p=nb[ordered], wait=jnp.zeros(ordered.size, bool), z=jnp.zeros((ordered.size, m), jnp.float32),
                    f=jnp.zeros(ordered.size, jnp.float32))
    if active.size:
        init["used"] = jnp.arange(n)[None] < nb[active][:, None]
    out = jax.lax.while_loop(going, body, init)
    final, count = out["state"], out["state"].count
    # Slot l's changes (the interaction that made count l + 1) go to the first checkpoint at or after
    # l + 1 (Q: none); the snapshots are the bootstrap alpha plus their cumulative sum.
    n_q = len(checkpoints)
    first_q = jnp.searchsorted(ckpt, jnp.arange(L) + 1)                          # (L,) in 0..Q
    inc = jax.vmap(lambda ch, de: jnp.zeros((n_q + 1, L), jnp.float32).at[first_q[:, None], ch].add(de))(
        out["changed"], out["deltas"])
    snaps = boot.alpha[:, None] + jnp.cumsum(inc[:, :n_q], axis=1)
    reached = ckpt[None] <= count[:, None]
    at_ckpt = jnp.take_along_axis(out["consumed_at"], jnp.clip(ckpt - 1, 0, L - 1)[None].repeat(R, 0), axis=1)
    consumed = jnp.where(ckpt[None] <= nb[:, None], nb[:, None], at_ckpt)
    return StreamResult(snapshots=jnp.where(reached[..., None], snaps, final.alpha[:, None]), reached=reached,
                        consumed=jnp.where(reached, consumed, out["n_used"][:, None]), interactions=count,
                        candidates=out["n_used"], final=final)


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
    final = jax.tree.map(lambda x: x[0], res.final)
    sa = final.alpha * final.s
    return jnp.dot(sa, final.Z, precision=_HI), sa.sum(), res
