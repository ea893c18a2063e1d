"""What the sweep runs and what it gives: `Cell` (rule, n_bootstrap, tau), the paper's cells,
`GridConfig` (cells, orderings, ReliefF's m and k, checkpoints, the SVM, the scaling; checked
against the data) and `GridResult` (the scored models, axes A, O, S, Q); `distinct_cells`, the cells
that need a run of their own."""
from __future__ import annotations

import dataclasses
import math

import jax

from curiojax.data.file import LearnData
from curiojax.infra.errors import check
from curiojax.learning import learner


@dataclasses.dataclass(frozen=True)
class Cell:
    """rule: "curious", "random" or "lasvm" (see `curiojax.learning.learner`). n_bootstrap: bootstrap samples.
    tau: curiosity threshold in margin units (used by "curious" only; inf = interact always)."""

    rule: str = "curious"
    n_bootstrap: int = 50
    tau: float = 0.5


# Fig. 5: n_bootstrap at tau = 0.5; Fig. 6: tau at n_bootstrap = 50 (its tau = 0.5 run repeats one of Fig. 5's).
PAPER_CELLS = (tuple(Cell("curious", nb, 0.5) for nb in (10, 25, 50, 100))
                  + tuple(Cell("curious", 50, t) for t in (0.05, 0.1, 0.5, 1.0, math.inf)))


SCALINGS = ("none", "bootstrap", "pool", "minmax", "center")
BEYOND_CELLS = (Cell("random", 50, math.inf), Cell("lasvm", 50, math.inf))


Setting = Cell  # the older name of a cell


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """cells: the (rule, n_bootstrap, tau) cells. orderings: random orderings of the pool.
    n_select: features kept by ReliefF (m). neighbours: ReliefF hits and misses per sample.
    checkpoints: interaction counts reported; curve_every: learning-curve spacing (interactions).
    svm: the learner's settings. orderings_per_chunk: orderings run at once (None: as fit memory).
    scaling: what the SVM sees of the selected features: "none", the features as they are (metres and
    histogram fractions); "bootstrap", each standardised with the bootstrap set's mean and std; "pool"
    (default), each standardised with the mean and std of the whole candidate pool (its scans, not its
    labels: the candidates are there before the robot acts); "minmax", the pool's range of each mapped onto [0, 1]
    (LIBSVM's svm-scale); "center", the pool's mean taken off, the scale kept. A std (range) below 1e-6
    counts as 1. The measured comparison: docs/design.md, "Feature scaling"."""

    cells: tuple[Cell, ...] = PAPER_CELLS
    orderings: int = 10
    n_select: int = 2500
    neighbours: int = 10
    checkpoints: tuple[int, ...] = (100, 250, 400)
    curve_every: int = 10
    svm: learner.SVMConfig = learner.SVMConfig()
    orderings_per_chunk: int | None = None
    scaling: str = "pool"

    @property
    def score_at(self) -> tuple[int, ...]:
        """Sorted interaction counts at which the model is kept and scored."""
        top = max(self.checkpoints)
        return tuple(sorted(set(range(self.curve_every, top + 1, self.curve_every)) | set(self.checkpoints)))

    @property
    def bootstrap_sizes(self) -> tuple[int, ...]:
        """The distinct n_bootstrap values, ascending: one ReliefF selection each per ordering and action."""
        return tuple(sorted({s.n_bootstrap for s in self.cells}))

    def validate(self, data: LearnData) -> None:
        n, d = data.X_train.shape
        check(len(self.cells) >= 1, "cells", "a non-empty tuple of Cell", self.cells)
        for i, s in enumerate(self.cells):
            check(s.rule in learner.RULES, f"cells[{i}].rule", f"one of {sorted(learner.RULES)}", s.rule)
            check(isinstance(s.n_bootstrap, int) and 1 <= s.n_bootstrap < n, f"cells[{i}].n_bootstrap",
                   f"an integer in 1..{n - 1} (the pool has {n} candidates)", s.n_bootstrap)
            check(float(s.tau) >= 0, f"cells[{i}].tau", "in [0, inf]", s.tau)
        check(self.orderings >= 1, "orderings", ">= 1", self.orderings)
        check(1 <= self.n_select <= d, "n_select", f"in 1..{d} (the number of features)", self.n_select)
        check(self.neighbours >= 1, "neighbours", ">= 1", self.neighbours)
        check(len(self.checkpoints) >= 1 and all(int(c) >= 1 for c in self.checkpoints), "checkpoints",
               "a non-empty tuple of interaction counts >= 1", self.checkpoints)
        check(self.curve_every >= 1, "curve_every", ">= 1", self.curve_every)
        check(self.svm.C > 0, "svm.C", "> 0", self.svm.C)
        check(self.svm.bias in learner.BIASES, "svm.bias", f"one of {', '.join(learner.BIASES)}", self.svm.bias)
        check(self.svm.reprocess >= 0, "svm.reprocess", ">= 0", self.svm.reprocess)
        check(self.svm.finish >= 0, "svm.finish", ">= 0", self.svm.finish)
        check(self.svm.tol > 0, "svm.tol", "> 0", self.svm.tol)
        check(self.svm.bootstrap_steps >= 1, "svm.bootstrap_steps", ">= 1", self.svm.bootstrap_steps)
        check(self.svm.lasvm_candidates >= 1, "svm.lasvm_candidates", ">= 1", self.svm.lasvm_candidates)
        check(self.orderings_per_chunk is None or self.orderings_per_chunk >= 1, "orderings_per_chunk",
               "None or >= 1", self.orderings_per_chunk)
        check(self.scaling in SCALINGS, "scaling", f"one of {', '.join(SCALINGS)}", self.scaling)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GridResult:
    """Axes: A actions, O orderings, S cells (as in GridConfig.cells), Q scored counts (score_at), U distinct
    n_bootstrap (GridConfig.bootstrap_sizes), m selected features.

    accuracy: (A, O, S, Q) float32 test accuracy (fraction) of the model at each checkpoint;
    balanced_accuracy, auc: the same models' balanced accuracy and ROC AUC (`curiojax.learning.scores`; auc NaN
    when the test labels have one class).
    violation: (A, O, S, Q) float32 the scored model's KKT violation on the samples it had labelled
    (margin units, `learner.violation`): <= svm.tol where the solver converged.
    reached: (A, O, S, Q) bool the checkpoint's interaction happened; else the final model was scored.
    consumed: (A, O, S, Q) int32 candidates used (bootstrap included) when the checkpoint was reached.
    interactions, candidates: (A, O, S) int32 totals at the end of the stream.
    selected: (A, O, U, m) int32 ReliefF's features, best first.
    """

    accuracy: jax.Array
    balanced_accuracy: jax.Array
    auc: jax.Array
    violation: jax.Array
    reached: jax.Array
    consumed: jax.Array
    interactions: jax.Array
    candidates: jax.Array
    selected: jax.Array


def distinct_cells(cells: tuple[Cell, ...]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The cells that need a run of their own, and the run of each cell.

    Settings with equal (rule, n_bootstrap, tau) give equal results (the stream key only matters to
    "lasvm", whose cells all keep their own run), so each is run once: e.g. the paper's tau = 0.5,
    n_bootstrap = 50 cell, in both Fig. 5 and Fig. 6. Returns (first setting index of each run,
    run index of each setting)."""
    first, run_of, seen = [], [], {}
    for i, st in enumerate(cells):
        key = (st.rule, st.n_bootstrap, float(st.tau)) if st.rule != "lasvm" else i
        if key not in seen:
            seen[key] = len(first)
            first.append(i)
        run_of.append(seen[key])
    return tuple(first), tuple(run_of)
