"""The paper's claims tested on a results folder: paired differences over orderings, with intervals and tests.

An ordering is one random order of the candidate pool, the same for every cell of a sweep (the bootstrap
set of n_bootstrap = b is its first b candidates), so two cells are compared ordering by ordering: the
difference d_o = score(cell A, ordering o) - score(cell B, ordering o) (for the batch ceiling, one
number per action, d_o = score(A, o) - ceiling). Per comparison:

- the median of d over the orderings and its 95% percentile bootstrap interval (`BOOTSTRAP` resamples of
  the orderings, fixed seed);
- the Wilcoxon signed-rank test of d (zeros dropped, tied |d| at their mean rank), its null distribution
  by flipping the signs: exact up to `EXACT_UP_TO` non-zero differences, else `FLIPS` random flips;
- a verdict at alpha = 0.05. "better" claims (A above B): *holds* when the two-sided p < alpha and the
  median is positive, *contradicted* when p < alpha and it is negative, else *inconclusive*.
  "as good as" claims (A not worse than B by more than the margin `MARGIN`, 1 point): the one-sided test
  of d + margin > 0 (holds at p < alpha), and *contradicted* when d + margin < 0 is significant instead
  (the p reported is always that of the claim's own test: near 1 for a contradicted claim).

A comparison of two learners that both sit at chance (the median pooled score of each within MARGIN of
the chance level: the majority rate for accuracy, 0.5 for balanced accuracy and AUC) is *inconclusive*
whatever its test says (`at_chance`): two learners that answer "blocked" everywhere are equal, and that
equality says nothing about the paper's claim.

A claim over several comparisons (tau = 0.5 against each other tau, at two checkpoints) holds when every
one holds, is contradicted when any is, else inconclusive. "pooled" compares each ordering's score
averaged over the actions; each action is also tested alone. No correction for multiple comparisons.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import numpy as np

from curiojax.learning.grid_config import Cell

ALPHA = 0.05
MARGIN = 0.01        # (fraction) an "as good as" claim allows the other cell to be this much better
BOOTSTRAP = 10_000   # resamples of the orderings for the interval of the median
FLIPS = 100_000      # random sign flips for the signed-rank null beyond EXACT_UP_TO pairs
EXACT_UP_TO = 16
SEED = 0
HOLDS, CONTRADICTED, INCONCLUSIVE = "holds", "contradicted", "inconclusive"


@dataclasses.dataclass(frozen=True)
class Comparison:
    """One paired comparison: cell a against cell b (None: the batch ceiling) at a checkpoint. kind:
    "better" (a above b) or "as good" (a not below b by more than MARGIN)."""

    a: Cell
    b: Cell | None
    checkpoint: int
    kind: str


@dataclasses.dataclass(frozen=True)
class Claim:
    """A finding of the paper: its name, its words and the comparisons it rests on."""

    name: str
    text: str
    comparisons: tuple[Comparison, ...]


def signed_rank_p(d: np.ndarray, alternative: str = "two-sided", rng: np.random.Generator | None = None) -> float:
    """p-value of the Wilcoxon signed-rank test of the paired differences d (n,): "two-sided", "greater"
    (median above 0) or "less". Zeros are dropped; ties share their mean rank; the null distribution of
    the positive rank sum comes from sign flips (exact up to EXACT_UP_TO differences, else FLIPS random
    ones, whose p is (k + 1) / (FLIPS + 1): at least 1e-5). 1.0 without data."""
    d = np.asarray(d, np.float64)
    d = d[d != 0]
    n = len(d)
    if n == 0:
        return 1.0
    a = np.abs(d)
    order = np.argsort(a, kind="stable")
    ranks = np.empty(n)
    ranks[order] = np.arange(1, n + 1)
    _, inv, counts = np.unique(a, return_inverse=True, return_counts=True)
    ranks = (np.bincount(inv, ranks) / counts)[inv]
    observed = ranks[d > 0].sum()
    if n <= EXACT_UP_TO:
        signs = np.array(list(itertools.product((0.0, 1.0), repeat=n)))
    else:
        signs = _random_signs(n) if rng is None else (rng.random((FLIPS, n)) < 0.5).astype(np.float64)
    null = signs @ ranks
    eps = 1e-9 * ranks.sum()  # the rank sums are sums of halves: compare with a tolerance
    # exact: the share of all flips as extreme; random flips: (k + 1) / (FLIPS + 1), never 0
    extra = 0 if n <= EXACT_UP_TO else 1
    greater = (float(np.sum(null >= observed - eps)) + extra) / (len(null) + extra)
    less = (float(np.sum(null <= observed + eps)) + extra) / (len(null) + extra)
    if alternative == "greater":
        return greater
    if alternative == "less":
        return less
    return min(1.0, 2.0 * min(greater, less))


@functools.lru_cache(maxsize=4)
def _random_signs(n: int) -> np.ndarray:
    """(FLIPS, n) 0/1 signs from SEED: the same for every test of n differences, so drawn once."""
    return (np.random.default_rng(SEED).random((FLIPS, n)) < 0.5).astype(np.float64)


def median_interval(d: np.ndarray, rng: np.random.Generator | None = None) -> tuple[float, float, float]:
    """(median, low, high): the median of d (n,) and its 95% percentile bootstrap interval (BOOTSTRAP
    resamples of the n positions, from SEED unless rng)."""
    d = np.asarray(d, np.float64)
    n = len(d)
    counts = _resample_counts(n) if rng is None else _draw_counts(rng, n)
    # held[r, j]: resample r's draws among d's j + 1 smallest values; its k-th smallest (0-based) is d's
    # j-th smallest for the first j where held > k: the same numbers as sorting every resample.
    order = np.argsort(d, kind="stable")
    rank = np.empty(n, np.intp)
    rank[order] = np.arange(n)
    held = counts @ (rank[:, None] <= np.arange(n)[None]).astype(np.float32)   # (BOOTSTRAP, n) draws up to each
    ordered = d[order]
    kth = lambda k: ordered[np.count_nonzero(held <= k, axis=1)]          # noqa: E731
    boots = kth(n // 2) if n % 2 else (kth(n // 2 - 1) + kth(n // 2)) / 2
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return float(np.median(d)), float(lo), float(hi)


def _draw_counts(rng: np.random.Generator, n: int) -> np.ndarray:
    """(BOOTSTRAP, n) float32: how often each of n positions is drawn in each of BOOTSTRAP resamples of n
    draws from rng (whole numbers, exact)."""
    draws = rng.integers(0, n, (BOOTSTRAP, n))
    rows = np.arange(BOOTSTRAP)[:, None] * n
    return np.bincount((rows + draws).ravel(), minlength=BOOTSTRAP * n).reshape(BOOTSTRAP, n).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _resample_counts(n: int) -> np.ndarray:
    """`_draw_counts` from SEED: the same for every interval of n differences, so drawn once."""
    return _draw_counts(np.random.default_rng(SEED), n)


def verdict(d: np.ndarray, kind: str) -> dict:
    """The test of one set of paired differences d (n,) (see the module docstring): {"orderings",
    "median", "ci95", "p", "verdict"}; for kind "as good" p is the one-sided p of d + MARGIN > 0."""
    d = np.asarray(d, np.float64)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return {"orderings": 0, "median": None, "ci95": None, "p": None, "verdict": INCONCLUSIVE}
    med, lo, hi = median_interval(d)
    if kind == "better":
        p = signed_rank_p(d)
        v = HOLDS if p < ALPHA and med > 0 else CONTRADICTED if p < ALPHA and med < 0 else INCONCLUSIVE
    else:
        p = signed_rank_p(d + MARGIN, "greater")
        v = HOLDS if p < ALPHA else CONTRADICTED if signed_rank_p(d + MARGIN, "less") < ALPHA else INCONCLUSIVE
    return {"orderings": int(len(d)), "median": med, "ci95": [lo, hi], "p": p, "verdict": v}


def combine(verdicts: list[str]) -> str:
    """A claim over several comparisons: holds if all hold, contradicted if any is, else inconclusive."""
    if verdicts and all(v == HOLDS for v in verdicts):
        return HOLDS
    return CONTRADICTED if CONTRADICTED in verdicts else INCONCLUSIVE


def paper_claims(cells: list[Cell], checkpoints: list[int], ceiling: bool) -> list[Claim]:
    """The paper's findings that the cells of a sweep can test (a claim whose cells or checkpoints are
    missing is left out)."""
    have = set(cells)
    cur = lambda nb, tau: Cell("curious", nb, tau)
    at = lambda *cs: [c for c in cs if c in checkpoints]
    claims = []

    def add(name, text, comps):
        comps = tuple(c for c in comps if c.a in have and (c.b is None or c.b in have))
        if comps:
            claims.append(Claim(name, text, comps))

    add("bootstrap_10_below_25", "n_bootstrap = 25 learns better than 10 by the 100th interaction (Fig. 5)",
        [Comparison(cur(25, 0.5), cur(10, 0.5), c, "better") for c in at(100)])
    add("bootstrap_25_as_good_as_100", "n_bootstrap = 25 is as good as 100 by the 400th interaction (Fig. 5)",
        [Comparison(cur(25, 0.5), cur(100, 0.5), c, "as good") for c in at(400)])
    others = sorted(c.tau for c in have if c.rule == "curious" and c.n_bootstrap == 50 and c.tau != 0.5)
    add("tau_0.5_best", "tau = 0.5 is at least as good as every other tau at the 250th and 400th (Fig. 6)",
        [Comparison(cur(50, 0.5), cur(50, t), c, "as good") for c in at(250, 400) for t in others])
    add("curiosity_helps", "curiosity (tau = 0.5) learns better than no curiosity at the same number of "
        "interactions (Fig. 6)", [Comparison(cur(50, 0.5), cur(50, math.inf), c, "better") for c in at(100, 250, 400)])
    if ceiling:
        add("reaches_ceiling", "the curious learner (tau = 0.5, n_bootstrap = 50) at the 400th interaction is "
            "as good as the batch SVM on all candidates", [Comparison(cur(50, 0.5), None, c, "as good") for c in at(400)])
    return claims


def evaluate(scores: np.ndarray, cells: list[Cell], checkpoints: list[int], ceiling: np.ndarray | None,
             claims: list[Claim], chance: np.ndarray | float | None = None) -> list[dict]:
    """The claims tested on scores (C, A, O, Q) (cells x actions x orderings x checkpoints, NaN where
    undefined) with ceiling (A,) or None; chance: the score of answering one label everywhere, per
    action (A,) or one number (None: not checked). Returns JSON-ready dicts, one per claim: its verdict,
    and per comparison the pooled test and one per action."""
    n_actions = scores.shape[1]
    chance = None if chance is None else np.broadcast_to(np.asarray(chance, np.float64), (n_actions,))
    ci = {c: i for i, c in enumerate(cells)}
    qi = {q: i for i, q in enumerate(checkpoints)}
    out = []
    for claim in claims:
        comps = []
        for cmp in claim.comparisons:
            a = scores[ci[cmp.a], :, :, qi[cmp.checkpoint]]                         # (A, O)
            b = np.broadcast_to(ceiling[:, None], a.shape) if cmp.b is None else scores[ci[cmp.b], :, :, qi[cmp.checkpoint]]
            d = a - b
            whole = np.all(np.isfinite(d), axis=1)            # an action whose score is undefined is left out
            pooled = verdict(np.mean(d[whole], axis=0) if whole.any() else np.array([]), cmp.kind)
            per_action = [verdict(row, cmp.kind) for row in d]
            if chance is not None and whole.any():
                near = lambda x, c: bool(abs(np.median(x) - c) <= MARGIN)
                pooled["at_chance"] = near(a[whole].mean(0), chance[whole].mean()) and \
                    near(b[whole].mean(0), chance[whole].mean())
                for r, ra, rb, c in zip(per_action, a, b, chance):
                    r["at_chance"] = bool(np.all(np.isfinite(ra))) and near(ra, c) and near(rb, c)
                for r in [pooled] + per_action:
                    if r.get("at_chance"):
                        r["verdict"] = INCONCLUSIVE
            comps.append({"a": _cell(cmp.a), "b": "ceiling" if cmp.b is None else _cell(cmp.b),
                          "checkpoint": cmp.checkpoint, "kind": cmp.kind, "pooled": pooled, "per_action": per_action})
        out.append({"claim": claim.name, "text": claim.text,
                    "verdict": combine([c["pooled"]["verdict"] for c in comps]), "comparisons": comps})
    return out


def _cell(c: Cell) -> dict:
    return {"rule": c.rule, "n_bootstrap": c.n_bootstrap, "tau": "inf" if math.isinf(c.tau) else c.tau}
