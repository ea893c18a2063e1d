"""The nonlinear probe of the learnability audit: a one-hidden-layer MLP on the scan features, trained
with optax on every labelled training sample, one output per action.

`fit_probe(X, Y, X_test, ProbeConfig(), key) -> (A, n_test)` decision values (logits: > 0 traversable).
It is not the paper's learner but a yardstick: how much of the label a flexible model can read from one
scan's features when it sees all of them labelled. Features are centred on the training set's mean
(standardising them inflates rare histogram bins, as it does for the SVM: docs/design.md); a fifth of the training set (seeded) is held out and the parameters with the lowest
held-out loss, evaluated every `eval_every` steps, are kept (early stopping). Minibatch AdamW; the whole
fit is one jitted `lax.scan`.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from curiojax.infra.spec import key, validate


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """The MLP and its training (units: samples, epochs)."""

    hidden: int = key(64, "hidden units of the MLP", lo=1, hi=4096)
    steps: int = key(2000, "AdamW steps", lo=1, hi=1_000_000)
    eval_every: int = key(50, "steps between two held-out evaluations (early stopping)", lo=1, hi=1_000_000)
    batch: int = key(128, "samples per AdamW step", lo=1, hi=65_536)
    learning_rate: float = key(1e-3, "AdamW step size", lo=1e-6, hi=1.0)
    weight_decay: float = key(1e-3, "AdamW weight decay", lo=0.0, hi=1.0)
    held_out: float = key(0.2, "fraction of the training samples held out for early stopping", lo=0.05, hi=0.5)
    scaling: str = key("center", 'what the MLP sees: `"center"`, the features less their training mean (metres '
                       'and histogram fractions keep their scale); `"standard"`, also divided by their std',
                       choices=("center", "standard"))

    def __post_init__(self):
        validate(self, "probe.")


def _init(key: jax.Array, d: int, hidden: int, a: int) -> dict:
    k1, k2 = jax.random.split(key)
    return {"w1": jax.random.normal(k1, (d, hidden)) * jnp.sqrt(2.0 / d), "b1": jnp.zeros(hidden),
            "w2": jax.random.normal(k2, (hidden, a)) * jnp.sqrt(1.0 / hidden), "b2": jnp.zeros(a)}


def _logits(params: dict, X: jax.Array) -> jax.Array:
    """(n, A) logits of standardised features X (n, d)."""
    return jax.nn.relu(X @ params["w1"] + params["b1"]) @ params["w2"] + params["b2"]


def _loss(params: dict, X: jax.Array, Y: jax.Array) -> jax.Array:
    """Mean sigmoid cross-entropy over samples and actions; Y (n, A) in {0, 1}."""
    return jnp.mean(optax.sigmoid_binary_cross_entropy(_logits(params, X), Y))


def fit_probe(X: np.ndarray, Y: np.ndarray, X_test: np.ndarray, config: ProbeConfig = ProbeConfig(),
              rng: jax.Array | None = None) -> np.ndarray:
    """Trains the MLP on X (n, d) with labels Y (A, n) in {0, 1}; returns (A, n_test) decision values of
    X_test (n_test, d). rng: the held-out split, the initialisation and the batches (default key(0))."""
    rng = jax.random.key(0) if rng is None else rng
    X, X_test = np.asarray(X, np.float32), np.asarray(X_test, np.float32)
    Y = np.atleast_2d(np.asarray(Y)).astype(np.float32).T                    # (n, A)
    mu, sd = X.mean(0), X.std(0)
    sd = np.where(sd > 1e-6, sd, 1.0) if config.scaling == "standard" else np.ones_like(mu)
    Z, Z_test = (X - mu) / sd, (X_test - mu) / sd
    n = len(Z)
    k_split, k_init, k_fit = jax.random.split(rng, 3)
    order = np.asarray(jax.random.permutation(k_split, n))
    n_val = max(1, int(round(config.held_out * n)))
    val, train = order[:n_val], order[n_val:]
    params = _fit(jnp.asarray(Z[train]), jnp.asarray(Y[train]), jnp.asarray(Z[val]), jnp.asarray(Y[val]),
                  _init(k_init, Z.shape[1], config.hidden, Y.shape[1]), k_fit, config)
    return np.asarray(_logits(params, jnp.asarray(Z_test))).T


@functools.partial(jax.jit, static_argnames=("config",))
def _fit(Z, Y, Z_val, Y_val, params, rng, config: ProbeConfig):
    """The parameters with the lowest held-out loss among those after every eval_every steps."""
    n = Z.shape[0]
    batch = min(config.batch, n)
    opt = optax.adamw(config.learning_rate, weight_decay=config.weight_decay)

    def step(c, k):
        p, s = c
        i = jax.random.permutation(k, n)[:batch]
        updates, s = opt.update(jax.grad(_loss)(p, Z[i], Y[i]), s, p)
        return (optax.apply_updates(p, updates), s), None

    def round_(carry, k):
        params, state, best, best_loss = carry
        (params, state), _ = jax.lax.scan(step, (params, state), jax.random.split(k, config.eval_every))
        loss = _loss(params, Z_val, Y_val)
        better = loss < best_loss
        best = jax.tree.map(lambda new, old: jnp.where(better, new, old), params, best)
        return (params, state, best, jnp.minimum(loss, best_loss)), loss

    rounds = max(1, config.steps // config.eval_every)
    start = (params, opt.init(params), params, _loss(params, Z_val, Y_val))
    (_, _, best, _), _ = jax.lax.scan(round_, start, jax.random.split(rng, rounds))
    return best
