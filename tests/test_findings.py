"""The findings (`curiojax.experiment.findings`): the signed-rank test against SciPy's exact Wilcoxon, the verdict rules,
and a results folder with planted effects whose report must name each claim's verdict."""
import csv
import itertools
import json
import math

import numpy as np
import pytest

from curiojax.experiment import findings, report
from curiojax.experiment.tables import CEILING_COLUMNS, RESULT_COLUMNS, format_tau
from curiojax.learning.grid_config import Cell


def test_signed_rank_matches_scipy_exact():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for n, shift in ((8, 0.0), (12, 0.5), (15, -0.3)):
        d = rng.normal(shift, 1.0, n)
        for alt in ("two-sided", "greater", "less"):
            want = stats.wilcoxon(d, alternative=alt, method="exact").pvalue
            assert abs(findings.signed_rank_p(d, alt) - want) < 1e-9, (n, alt)
    d = rng.normal(0.4, 1.0, 40)      # beyond EXACT_UP_TO: random flips, close to the exact value
    assert abs(findings.signed_rank_p(d) - stats.wilcoxon(d, method="exact").pvalue) < 0.01
    assert findings.signed_rank_p(np.zeros(5)) == 1.0


def test_median_interval_is_the_median_of_the_resamples():
    """The interval's bootstrap medians come from draw counts, not sorts: the same numbers as np.median
    of every resample, for odd and even n, tied values and a caller's generator."""
    rng = np.random.default_rng(3)
    for n, ties in ((1, False), (2, False), (7, True), (40, False), (100, True), (101, False)):
        d = np.round(rng.normal(size=n), 1) if ties else rng.normal(size=n)
        for seed in (None, 5):
            gen = np.random.default_rng(findings.SEED if seed is None else seed)
            draws = gen.integers(0, n, (findings.BOOTSTRAP, n))
            lo, hi = np.percentile(np.median(d[draws], axis=1), [2.5, 97.5])
            got = findings.median_interval(d, None if seed is None else np.random.default_rng(seed))
            assert got == (float(np.median(d)), float(lo), float(hi)), (n, ties, seed)


def test_table_reads_a_results_file_row_by_row(tmp_path):
    """`report.Table` (column by column) against a row-by-row reading of the same file: shuffled rows,
    empty scores, tau = inf, a cell's rows missing at one checkpoint."""
    rng = np.random.default_rng(4)
    cells = [("curious", 50, "0.5"), ("curious", 10, "inf"), ("lasvm", 50, "0.5"), ("curious", 100, "0.05")]
    rows = []
    for (rule, nb, tau), a, o, q in itertools.product(cells, (0, 2), (1, 0, 3), (100, 250, 400)):
        if (rule, q) == ("lasvm", 250):
            continue
        score = lambda: "" if rng.random() < 0.1 else f"{rng.random():.6f}"   # noqa: E731
        rows.append(dict(action=a, ordering=o, rule=rule, tau=tau, n_bootstrap=nb, checkpoint=q, accuracy=score(),
                         balanced_accuracy=score(), auc=score(), violation=score(),
                         candidates_used=int(rng.integers(50, 3000)), reached=int(rng.random() < 0.8)))
    rng.shuffle(rows)
    path = tmp_path / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, RESULT_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    t = report.Table(path, "checkpoint", "auc")
    key = lambda r: Cell(r["rule"], int(r["n_bootstrap"]), float(r["tau"]))   # noqa: E731
    assert t.cells == sorted({key(r) for r in rows}, key=report._cell_order)
    assert (t.actions, t.orderings, t.at) == ([0, 2], [0, 1, 3], [100, 250, 400])
    seen = np.zeros(t.reached.shape, bool)
    num = lambda v: np.nan if v == "" else float(v)   # noqa: E731
    for r in rows:
        i = (t.cells.index(key(r)), t.actions.index(r["action"]), t.orderings.index(r["ordering"]),
             t.at.index(r["checkpoint"]))
        seen[i] = True
        for m in report.METRICS:
            assert np.array_equal(t.scores[m][i], num(r[m]), equal_nan=True)
        assert np.array_equal(t.violation[i], num(r["violation"]), equal_nan=True)
        assert t.used[i] == r["candidates_used"] and t.reached[i] == (r["reached"] == 1)
    assert np.isnan(t.acc[~seen]).all() and not t.reached[~seen].any() and (~seen).sum() == 2 * 3 * 1
    assert t.acc is t.scores["auc"]


def test_a_cut_results_file_is_one_line_exit_2(tmp_path, capsys):
    """A results.csv whose row lost fields (a copy cut short), or a score that is not a number: `curiojax
    report` says where in one line, exit 2, and writes nothing."""
    from curiojax import cli
    row = ["0", "0", "curious", "0.5", "10", "100", "0.8", "0.8", "0.9", "0.001", "120", "1"]
    (tmp_path / "results.csv").write_text(",".join(RESULT_COLUMNS) + "\n" + ",".join(row) + "\n"
                                          + ",".join(row[:7]) + "\n")
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "results.csv line 3 has 7 fields" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]
    bad = row[:6] + ["high"] + row[7:]
    (tmp_path / "results.csv").write_text(",".join(RESULT_COLUMNS) + "\n" + ",".join(bad) + "\n")
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "column accuracy holds a value that is not a number" in err[0], err


def test_verdict_rules():
    up = np.linspace(0.02, 0.06, 10)
    assert findings.verdict(up, "better")["verdict"] == findings.HOLDS
    assert findings.verdict(-up, "better")["verdict"] == findings.CONTRADICTED
    noise = np.array([0.01, -0.01, 0.02, -0.02, 0.0, 0.005, -0.005, 0.015, -0.015, 0.001])
    assert findings.verdict(noise, "better")["verdict"] == findings.INCONCLUSIVE
    assert findings.verdict(noise, "as good")["verdict"] == findings.HOLDS            # within the 1-point margin
    assert findings.verdict(noise - 0.05, "as good")["verdict"] == findings.CONTRADICTED
    r = findings.verdict(up, "better")
    assert r["orderings"] == 10 and r["ci95"][0] <= r["median"] <= r["ci95"][1] and r["p"] == 2 / 1024
    assert findings.combine([findings.HOLDS, findings.INCONCLUSIVE]) == findings.INCONCLUSIVE


ORDERINGS = 12
CELLS = [Cell("curious", nb, 0.5) for nb in (10, 25, 100)] + [Cell("curious", 50, t) for t in (0.1, 0.5, 1.0, math.inf)]


def planted(cell: Cell, checkpoint: int, o: int, rng) -> float:
    """Planted scores: 25 above 10 at the 100th; 25 = 100; tau = 1 above 0.5 at the 250th; no curiosity
    below 0.5 everywhere; per-ordering noise of 0.5 point."""
    acc = 0.70 + 0.002 * o + rng.normal(0, 0.005)
    if cell.n_bootstrap == 10 and checkpoint == 100:
        acc -= 0.05
    if cell.tau == 1.0 and checkpoint == 250:
        acc += 0.05
    if math.isinf(cell.tau):
        acc -= 0.04
    return acc


def test_report_names_each_planted_verdict(tmp_path):
    rng = np.random.default_rng(0)
    with open(tmp_path / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RESULT_COLUMNS)
        for a in (0, 1):
            for o in range(ORDERINGS):
                for c in CELLS:
                    for q in (100, 250, 400):
                        acc = planted(c, q, o, rng)
                        # every model converged but those of tau = 0.1 at the 400th in ordering 3
                        viol = 0.05 if (c.tau == 0.1 and q == 400 and o == 3) else 4e-4
                        w.writerow([a, o, c.rule, format_tau(c.tau), c.n_bootstrap, q, acc, acc - 0.1, "",
                                    viol, q, 1])
    with open(tmp_path / "ceiling.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CEILING_COLUMNS)
        for a in (0, 1):
            w.writerow([a, 0.80, 0.75, "", 0.9, 50, 120, 1, 6e-4, 40, 0.6])   # 10 points above the curious learner
    report.make_report(tmp_path)
    got = json.loads((tmp_path / "findings.json").read_text())
    assert got["orderings"] == ORDERINGS
    verdicts = {c["claim"]: c["verdict"] for c in got["metrics"]["accuracy"]}
    assert verdicts == {"bootstrap_10_below_25": "holds", "bootstrap_25_as_good_as_100": "holds",
                        "tau_0.5_best": "contradicted", "curiosity_helps": "holds", "reaches_ceiling": "contradicted"}
    auc = {c["claim"]: c["verdict"] for c in got["metrics"]["auc"]}   # no AUC in the file: nothing to test
    assert set(auc.values()) == {"inconclusive"}
    tau = next(c for c in got["metrics"]["accuracy"] if c["claim"] == "tau_0.5_best")
    worse = [c for c in tau["comparisons"] if c["pooled"]["verdict"] == "contradicted"]
    assert [(c["b"]["tau"], c["checkpoint"]) for c in worse] == [(1.0, 250)]
    md = (tmp_path / "report.md").read_text()
    assert "## Findings" in md and "contradicted" in md and "ROC AUC" in md
    # the convergence section flags exactly the cell with a model beyond the tolerance (1e-3 by default)
    conv = md[md.index("## Convergence"):md.index("## Findings")]
    assert "**Not converged**: curious nb=50 τ=0.1.\n" in conv
    # ordering 3 at the 400th, both actions: 70 of its 2 x 12 x 3 = 72 models within tol
    assert "| curious nb=50 τ=0.1 | 97.2 | 0.0004 | 0.05 | **no** |" in conv
    assert "| curious nb=50 τ=0.5 | 100.0 | 0.0004 | 0.0004 | yes |" in conv


def test_two_learners_at_chance_are_inconclusive():
    """Both cells at the majority rate in every ordering: equal, so "as good as" would hold; at chance it
    is inconclusive, and a learner above chance against one at chance is still tested."""
    cells = [Cell("curious", 25, 0.5), Cell("curious", 100, 0.5)]
    scores = np.full((2, 1, 10, 1), 0.91)
    claims = [findings.Claim("c", "", (findings.Comparison(cells[0], cells[1], 400, "as good"),))]
    r = findings.evaluate(scores, cells, [400], None, claims, chance=np.array([0.91]))[0]["comparisons"][0]
    assert r["pooled"]["at_chance"] and r["pooled"]["verdict"] == "inconclusive" and r["pooled"]["p"] < 0.05
    scores[0] += np.linspace(0.03, 0.05, 10)[None, :, None]
    r = findings.evaluate(scores, cells, [400], None, claims, chance=np.array([0.91]))[0]["comparisons"][0]
    assert not r["pooled"]["at_chance"] and r["pooled"]["verdict"] == "holds"
