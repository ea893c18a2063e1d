"""Classification scores from labels and decision values, numpy: accuracy, balanced accuracy (the mean of
the two classes' recalls, 0.5 for any constant answer) and ROC AUC (the chance that a random positive
scores above a random negative, ties counting half), so that rare labels cannot hide behind accuracy."""
from __future__ import annotations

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
