"""The online stream: R runs of a selection rule over their orderings of the candidate pool, each from
its bootstrap model (`learner.bootstrap`), labelled in one batched step (`stream`); `fit_online`, one
run on a user's (X, y).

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

from curiojax.infra import xla
from curiojax.learning.learner import (CURIOUS, DUALS, LASVM, Lane, Pool, RULES, SVMConfig, SVMState,
                                       _HI, _TARGET, _admit, _refresh, bootstrap, slots_for)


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
    """`stream`'s loop carry. reading: `_Reading`; state: the R runs' `SVMState`; going (R,) int32: the
    steps a run finishing a checkpoint's model across labellings has taken (0: none finishing);
    consumed_at (R, L): the candidates used when each slot was labelled; snaps (R, Q, L), bias (R, Q),
    violation (R, Q): the checkpoints' models as learnt; used (A', n): the candidates each of the A'
    LASVM runs has drawn (None without LASVM runs)."""

    reading: _Reading
    state: SVMState
    going: jax.Array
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
    O(R L m), at every step. A checkpoint's finishing (up to cfg.finish steps) is done in one of two
    ways, chosen by the layout: with every run side by side (an accelerator) a finishing run takes its
    steps cfg.reprocess at a time alongside the other runs' labellings, reading nothing until its model is
    finished, so that no run's finishing stalls the R; otherwise (a CPU) the finishing runs go on in
    gathered groups at once (`reprocess`). A run's own steps are the same either way."""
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
    by_run = lambda mask, x: mask.reshape((R,) + (1,) * (x.ndim - 1))   # noqa: E731  (R,) against (R, ...)
    rows_r = jnp.arange(R)
    m = boot.w.shape[1]
    group_size = xla.side_by_side(R)
    interleave = group_size >= R   # every run side by side: finishing alongside the labellings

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

    def read(state, fin_o, r: _Reading) -> _Reading:
        """Every searching run of an ordering (interleaved: not finishing a model, fin_o (O,)) reads its
        next candidate: a hit waits to be labelled, a miss moves on, the end of the ordering ends the run."""
        done, p, wait = r.done, r.p, r.wait
        on = ~done[ordered] & ~wait & (p < n)
        if fin_o is not None:   # the read loop is the CPU's hottest: no masks where none can finish
            on = on & ~fin_o
        zq = look(lanes_o, pool, jnp.minimum(p, n - 1))
        fq = jnp.einsum("rm,rm->r", state.w[ordered], zq, precision=_HI) + state.b[ordered]
        hit = on & (~curious | (jnp.abs(fq) < tau_o))
        p = jnp.where(on & ~hit, p + 1, p)
        ended = on & ~hit & (p >= n)
        return _Reading(done=done.at[ordered].set(done[ordered] | ended),
                        n_used=r.n_used.at[ordered].set(jnp.where(ended, n, r.n_used[ordered])),
                        p=p, wait=wait | hit, z=jnp.where(hit[:, None], zq, r.z))

    def ready(fin, r: _Reading):
        """Whether to label now: half of the running runs (interleaved: not finishing, fin (R,)) wait
        (LASVM's always do), or none can read on."""
        live = ~r.done if fin is None else ~r.done & ~fin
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
        larger budget (a checkpoint's) that still violate go on in gathered groups (`xla.side_by_side`), so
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
        return jax.tree.map(lambda a, b: jnp.where(by_run(on, a), a, b), new, state)

    def advance(state, alpha, F, on, budget, going):
        """Interleaved REPROCESS: the runs `on` take their first cfg.reprocess steps, the runs finishing
        (going > 0) cfg.reprocess more; a run still violating below its budget goes on at the next
        labelling (its alpha and F carried, not refreshed). Returns (state, going)."""
        used = jnp.arange(L)[None] < state.count[:, None]
        s, K = state.s, state.K
        fin = going > 0
        run = on | fin
        k0 = jnp.where(fin, going, 0)
        alpha, F, k = steps(alpha, F, k0, s, K, used, run, jnp.minimum(budget, k0 + cfg.reprocess))
        still = run & (k < budget) & (viol(alpha, s, F, used) >= _TARGET * cfg.tol)
        stepped = dataclasses.replace(state, alpha=alpha, F=F)
        new = refresh(stepped)
        settled = run & ~still
        state = jax.tree.map(lambda a, b, c: jnp.where(by_run(settled, a), a, jnp.where(by_run(still, a), b, c)),
                             new, stepped, state)
        return state, jnp.where(still, k, 0)

    def solve(state, on, going):
        """PROCESS the new slot, then REPROCESS: at most cfg.reprocess steps, cfg.finish where the
        interaction is a checkpoint's (a scored model); interleaved, the finishing runs go on too.
        Returns (state, going)."""
        used = jnp.arange(L)[None] < state.count[:, None]
        budget = jnp.where(jnp.isin(state.count, ckpt), max(cfg.finish, cfg.reprocess), cfg.reprocess)
        alpha, F = first(state.alpha, state.s, state.F, state.K, used, state.count - 1)
        alpha, F = jnp.where(on[:, None], alpha, state.alpha), jnp.where(on[:, None], F, state.F)
        if interleave:
            return advance(state, alpha, F, on, budget, going)
        return reprocess(state, alpha, F, on, budget), going

    def learn(c: _Learning) -> _Learning:
        """Every waiting run labels its candidate (LASVM's pick theirs now), in one batched step."""
        r, state, used = c.reading, c.state, c.used
        done, was = r.done, c.going > 0
        z, p, on, n_used = jnp.zeros((R, m), jnp.float32), jnp.zeros(R, jnp.int32), jnp.zeros(R, bool), r.n_used
        if ordered.size:
            z, p = z.at[ordered].set(r.z), p.at[ordered].set(r.p)
            on = on.at[ordered].set(r.wait)
            n_used = n_used.at[ordered].set(jnp.where(r.wait, r.p + 1, n_used[ordered]))
        if active.size:
            live = ~done[active] & ~was[active]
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
        state, going = solve(state, on, c.going)
        fin = going > 0
        # the model of a checkpoint's interaction, kept once it is learnt and finished
        q = jnp.minimum(jnp.searchsorted(ckpt, state.count), n_q - 1)
        hit = (on | was) & ~fin & (ckpt[q] == state.count)
        v = viol(state.alpha, state.s, state.F, jnp.arange(L)[None] < state.count[:, None])
        done = done | ((state.count >= top) & ~fin)
        r = dataclasses.replace(r, n_used=n_used, done=done)
        if ordered.size:   # a run whose ordering ends with its candidate ends with it
            q_o = jnp.where(r.wait, r.p + 1, r.p)
            r = dataclasses.replace(r, p=q_o, wait=jnp.zeros_like(r.wait),
                                    done=done.at[ordered].set(done[ordered] | ((q_o >= n) & ~fin[ordered])))
        return _Learning(
            reading=r, state=state, going=going, used=used,
            snaps=c.snaps.at[rows_r, q].set(jnp.where(hit[:, None], state.alpha, c.snaps[rows_r, q])),
            bias=c.bias.at[rows_r, q].set(jnp.where(hit, state.b, c.bias[rows_r, q])),
            violation=c.violation.at[rows_r, q].set(jnp.where(hit, v, c.violation[rows_r, q])),
            consumed_at=c.consumed_at.at[rows_r, slot].set(jnp.where(on, n_used, c.consumed_at[rows_r, slot])))

    # Runs do not wait on each other to read: each reads on while its candidate is unlabelled (the inner
    # loop, whose carry holds no slots), and the labelling, the costly step batched over all runs, comes
    # once `ready`. A run's own sequence of steps does not depend on the others.
    def body(c: _Learning) -> _Learning:
        if ordered.size:
            state, fin = c.state, (c.going > 0 if interleave else None)
            fin_o = None if fin is None else fin[ordered]
            c = dataclasses.replace(c, reading=jax.lax.while_loop(lambda r: ~ready(fin, r),
                                                                  lambda r: read(state, fin_o, r), c.reading))
        return learn(c)

    boot_violation = viol(boot.alpha, boot.s, boot.F, jnp.arange(L)[None] < nb[:, None])
    o = ordered.size > 0
    init = _Learning(
        reading=_Reading(done=nb >= top, n_used=nb, p=nb[ordered] if o else None,
                         wait=jnp.zeros(ordered.size, bool) if o else None,
                         z=jnp.zeros((ordered.size, m), jnp.float32) if o else None),
        state=boot, going=jnp.zeros(R, jnp.int32), consumed_at=jnp.zeros((R, L), jnp.int32),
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


@functools.partial(jax.jit, static_argnames=("n_bootstrap", "rule", "checkpoints", "cfg"),
                   compiler_options=xla.SAME_SUMS)
def _fit_online(X, y, n_bootstrap, tau, rule, key, checkpoints, cfg):
    pool, lane = Pool.of(X, y), Lane.whole(X.shape[1])
    boot = bootstrap(pool, lane, n_bootstrap, slots_for(checkpoints, n_bootstrap, X.shape[0]), cfg)
    one = lambda x: jnp.asarray(x)[None]   # noqa: E731
    res = stream(pool, jax.tree.map(one, lane), jax.tree.map(one, boot), (rule,), one(tau), key[None],
                 checkpoints, cfg)
    return res.final.w[0], res.final.b[0], res
