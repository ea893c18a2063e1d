"""Classification scores from labels and decision values, numpy: accuracy, balanced accuracy (the mean of
the two classes' recalls, 0.5 for any constant answer) and ROC AUC (the chance that a random positive
scores above a random negative, ties counting half), so that rare labels cannot hide behind accuracy.
`batched` computes the three for many models at once in JAX (the grid's snapshots)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def accuracy(y: np.ndarray, f: np.ndarray) -> float:
    """Fraction of (n,) labels y in {0, 1} that the decision values f (n,) get right (f > 0: 1)."""
    return float(np.mean((np.asarray(f) > 0) == (np.asarray(y) == 1)))


def balanced_accuracy(y: np.ndarray, f: np.ndarray) -> float:
    """Mean recall of the two classes at the threshold 0; a class absent from y is left out."""
    y, pred = np.asarray(y) == 1, np.asarray(f) > 0
    recalls = [float(np.mean(pred[mask] == c)) for c, mask in ((True, y), (False, ~y)) if mask.any()]
    return float(np.mean(recalls))


def roc_auc(y: np.ndarray, f: np.ndarray) -> float | None:
    """ROC AUC of decision values f (n,) for labels y (n,) in {0, 1}, by the Mann-Whitney rank sum with
    ties at their mean rank; None when one class is absent."""
    y, f = np.asarray(y) == 1, np.asarray(f, np.float64)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return None
    order = np.argsort(f, kind="stable")
    ranks = np.empty(len(f))
    ranks[order] = np.arange(1, len(f) + 1)
    _, inverse, counts = np.unique(f, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, ranks)
    ranks = (sums / counts)[inverse]                       # ties share their mean rank
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def scores(y: np.ndarray, f: np.ndarray) -> dict:
    """{"accuracy", "balanced_accuracy", "auc"} of labels y (n,) and decision values f (n,)."""
    return {"accuracy": accuracy(y, f), "balanced_accuracy": balanced_accuracy(y, f), "auc": roc_auc(y, f)}


def batched(y, f):
    """JAX twins of the three scores for R models at once, inside a jit: y (n,) labels in {0, 1}, f (R, n)
    decision values -> (accuracy, balanced_accuracy, auc), each (R,) float32; auc NaN when y has one class.
    The AUC ranks each row by sorting (ties at their mean rank), O(R n log n)."""
    pos = y == 1
    n_pos, n_neg = jnp.sum(pos), jnp.sum(~pos)
    pred = f > 0
    acc = jnp.mean(pred == pos[None], axis=1)
    tpr = jnp.sum(pred & pos[None], axis=1) / jnp.maximum(n_pos, 1)
    tnr = jnp.sum(~pred & ~pos[None], axis=1) / jnp.maximum(n_neg, 1)
    bal = jnp.where(n_pos == 0, tnr, jnp.where(n_neg == 0, tpr, 0.5 * (tpr + tnr)))
    s = jnp.sort(f, axis=1)
    below = _row_searchsorted(s, f, "left")
    upto = _row_searchsorted(s, f, "right")
    ranks = 0.5 * (below + upto + 1).astype(jnp.float32)                    # 1-based, ties at their mean
    u = jnp.sum(jnp.where(pos[None], ranks, 0.0), axis=1) - n_pos * (n_pos + 1) / 2
    auc = jnp.where((n_pos > 0) & (n_neg > 0), u / jnp.maximum(n_pos * n_neg, 1), jnp.nan)
    return acc, bal.astype(jnp.float32), auc.astype(jnp.float32)


def _row_searchsorted(sorted_rows, values, side):
    """Row-wise jnp.searchsorted: sorted_rows (R, n), values (R, n) -> (R, n) int32."""
    return jax.vmap(lambda s, v: jnp.searchsorted(s, v, side=side))(sorted_rows, values).astype(jnp.int32)
