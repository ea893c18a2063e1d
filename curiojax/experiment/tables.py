"""The results folder's tables as text: results.csv (the checkpoints) and curves.csv (every scored
interaction count) from the finished parts, and ceiling.csv with the majority rate beside it; one
format for every score (6 decimals, empty when undefined) and every KKT violation (3 digits)."""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from curiojax.data.file import LearnData


METRICS = ("accuracy", "balanced_accuracy", "auc")   # test scores of every model (`curiojax.learning.scores`)
RESULT_COLUMNS = ("action", "ordering", "rule", "tau", "n_bootstrap", "checkpoint") + METRICS + (
    "violation", "candidates_used", "reached")


CURVE_COLUMNS = ("action", "ordering", "rule", "tau", "n_bootstrap", "interactions") + METRICS + (
    "violation", "reached")


CEILING_COLUMNS = ("action",) + METRICS + ("train_accuracy", "features", "candidates", "converged", "violation",
                                           "passes", "majority")


def format_tau(t: float) -> str:
    return "inf" if math.isinf(t) else f"{t:g}"


def tables(parts: dict[int, dict], cells, score_at: tuple[int, ...], checkpoints: tuple[int, ...]) -> tuple[str, str]:
    """results.csv and curves.csv text from the parts {action: arrays (O, C, Q) of GridResult fields}.

    results: the `checkpoints`; curves: every scored interaction count (`GridConfig.score_at`).
    accuracy, balanced_accuracy, auc: test scores (fractions; auc empty when the test labels have one
    class); violation: the model's KKT violation on the samples it had labelled (margin units; converged
    at <= [learn] tol); candidates_used: candidates of the pool consumed, bootstrap included; reached: 1
    when the checkpoint's interaction happened (else the final model was scored)."""
    q_of = {c: i for i, c in enumerate(score_at)}
    res, cur = io.StringIO(), io.StringIO()
    wr, wc = csv.writer(res, lineterminator="\n"), csv.writer(cur, lineterminator="\n")
    wr.writerow(RESULT_COLUMNS)
    wc.writerow(CURVE_COLUMNS)
    for a in sorted(parts):
        p = parts[a]
        reached, consumed, viol = p["reached"], p["consumed"], p["violation"]
        for o in range(reached.shape[0]):
            for ci, cell in enumerate(cells):
                head = (a, o, cell.rule, format_tau(cell.tau), cell.n_bootstrap)
                for c in checkpoints:
                    q = q_of[c]
                    wr.writerow(head + (c,) + tuple(_score(p[m][o, ci, q]) for m in METRICS)
                                + (_violation(viol[o, ci, q]), int(consumed[o, ci, q]), int(reached[o, ci, q])))
                for c, q in q_of.items():
                    wc.writerow(head + (c,) + tuple(_score(p[m][o, ci, q]) for m in METRICS)
                                + (_violation(viol[o, ci, q]), int(reached[o, ci, q])))
    return res.getvalue(), cur.getvalue()


def _score(v) -> str:
    """A score as written in the tables: 6 decimals, empty when undefined (NaN)."""
    return "" if np.isnan(v) else f"{v:.6f}"


def _violation(v) -> str:
    """A KKT violation as written in the tables: 3 significant digits (margin units)."""
    return f"{v:.3g}"


def majority_rate(data: LearnData, actions: tuple[int, ...]) -> np.ndarray:
    """(A,) test accuracy of always answering each action's commoner training label: the floor any
    classifier must beat."""
    idx = np.asarray(actions)
    common = np.asarray(data.y_train)[idx].mean(1) >= 0.5
    return (np.asarray(data.y_test)[idx] == common[:, None]).mean(1)


def ceiling_table(ceiling: dict, majority: np.ndarray, actions: tuple[int, ...], n: int) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CEILING_COLUMNS)
    for i, a in enumerate(actions):
        w.writerow((a,) + tuple(_score(ceiling[m][i]) for m in METRICS) + (
            f"{ceiling['train_accuracy'][i]:.6f}", int(ceiling["features"]), n, int(ceiling["converged"][i]),
            _violation(ceiling["gap"][i]), int(ceiling["passes"][i]), f"{majority[i]:.6f}"))
    return buf.getvalue()
