"""Reports of a results folder: the paper's box-and-whisker figures, learning curves and report.md.

Reads results.csv and curves.csv (and ceiling.csv, label_stats.json, meta.json, config.json when there)
and writes, atomically:

    fig5.png     Fig. 5 of the paper: rule "curious" at tau = 0.5, one group per n_bootstrap
    fig6.png     Fig. 6: rule "curious" at n_bootstrap = 50, one group per tau (inf drawn as "none")
    rules.png    the rules side by side at one n_bootstrap (when "random" or "lasvm" cells are present)
    curves.png   learning curves: median and interquartile band of the test accuracy against interactions
    report.md    tables of medians and IQRs, the ceiling, the label statistics

Each box figure has one box per checkpoint in every group (the paper: the 100th, 250th and 400th
interaction), each box over the orderings, and one panel per action after a first panel pooled over
the actions: there a sample is one ordering's accuracy averaged over the actions, so the box is still
over the orderings. A figure is drawn only when its settings are present (at least two groups).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from curiojax.experiment import findings, plots
from curiojax.infra.errors import ConfigError
from curiojax.infra.io import save_figure, write_text_atomic
from curiojax.learning.grid_config import Cell

METRICS = ("accuracy", "balanced_accuracy", "auc")   # the score columns of results.csv (`curiojax.experiment.sweep`)
METRIC_NAMES = {"accuracy": "accuracy", "balanced_accuracy": "balanced accuracy", "auc": "ROC AUC"}
FIG5_TAU = 0.5       # the paper's Fig. 5 varies n_bootstrap at this tau
FIG6_NB = 50         # and Fig. 6 varies tau at this n_bootstrap
DEFAULT_TOL = 1e-3   # [learn] tol where config.json does not say


class Table:
    """A long table pivoted to arrays. cells: sorted `grid_config.Cell`s; actions, orderings, at:
    the sorted values of those columns ('at' = checkpoint or interactions). scores: {metric: (C, A, O, Q)}
    of the METRICS the file has (NaN where undefined); acc: scores[metric], the one figures and tables
    show; used: (C, A, O, Q) candidates used (NaN where the file has no such column); reached: (C, A, O, Q);
    violation: (C, A, O, Q) the models' KKT violations (NaN where the file has no such column)."""

    def __init__(self, path: Path, at: str, metric: str = "accuracy"):
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            rows = list(reader)
        if not header or not rows:
            raise ConfigError(f"{path} has no rows")
        short = next((i for i, r in enumerate(rows) if len(r) != len(header)), None)
        if short is not None:
            raise ConfigError(f"{path} line {short + 2} has {len(rows[short])} fields, the header {len(header)}")
        cols = list(zip(*rows))   # column by column: a sweep of 100 orderings has 250,000 rows
        col = dict(zip(header, cols))
        present = [m for m in METRICS if m in col]
        if metric not in present:
            raise ConfigError(f"{path} has no column {metric} (it has {', '.join(present)}; a results folder "
                              "of an older version: rerun the sweep)")

        cell = lambda t: Cell(*(f(v) for f, v in zip((str, int, float), t.split("\x1f"))))   # noqa: E731
        keys = [f"{r}\x1f{b}\x1f{t}" for r, b, t in zip(col["rule"], col["n_bootstrap"], col["tau"])]
        self.cells, ci = _distinct(keys, cell, _cell_order)
        self.actions, ai = _distinct(col["action"], int)
        self.orderings, oi = _distinct(col["ordering"], int)
        self.at, qi = _distinct(col[at], int)
        shape = (len(self.cells), len(self.actions), len(self.orderings), len(self.at))
        i = (ci, ai, oi, qi)
        self.scores = {m: np.full(shape, np.nan) for m in present}
        self.used, self.reached = np.full(shape, np.nan), np.zeros(shape, bool)
        self.violation = np.full(shape, np.nan)
        for m in present:
            self.scores[m][i] = _numbers(col[m], path, m)
        self.reached[i] = np.asarray(col["reached"]) == "1"
        if "candidates_used" in col:
            self.used[i] = _numbers(col["candidates_used"], path, "candidates_used")
        if "violation" in col:
            self.violation[i] = _numbers(col["violation"], path, "violation")
        self.metric, self.metric_name, self.acc = metric, METRIC_NAMES[metric], self.scores[metric]

    def pooled(self) -> np.ndarray:
        """(C, O, Q): each ordering's accuracy averaged over the actions."""
        return self.acc.mean(axis=1)


def _distinct(values, parse, key=None) -> tuple[list, np.ndarray]:
    """A CSV column's distinct values, parsed and sorted (by key), and each row's index among them."""
    text, inv = np.unique(np.asarray(values), return_inverse=True)
    parsed = [parse(t) for t in text]
    distinct = sorted(set(parsed), key=key)
    where = {v: i for i, v in enumerate(distinct)}
    return distinct, np.asarray([where[v] for v in parsed], np.intp)[inv.ravel()]


def _numbers(values, path: Path, name: str) -> np.ndarray:
    """A CSV column as float64, NaN where empty."""
    v = np.asarray(values)
    try:
        return np.where(v == "", "nan", v).astype(np.float64)
    except ValueError:
        raise ConfigError(f"{path} column {name} holds a value that is not a number") from None


def _cell_order(c: Cell):
    return ({"curious": 0, "random": 1, "lasvm": 2}.get(c.rule, 3), c.n_bootstrap, c.tau)


def tau_label(t: float) -> str:
    return "none" if math.isinf(t) else f"{t:g}"


def cell_label(c: Cell) -> str:
    if c.rule == "curious":
        return f"curious nb={c.n_bootstrap} τ={tau_label(c.tau)}"
    return f"{c.rule} nb={c.n_bootstrap}"


def figure_groups(cells: list[Cell]) -> dict[str, tuple[str, list[tuple[str, Cell]]]]:
    """The box figures whose settings are present: name -> (title, [(group label, cell)])."""
    out = {}
    fig5 = sorted((c for c in cells if c.rule == "curious" and c.tau == FIG5_TAU), key=lambda c: c.n_bootstrap)
    if len(fig5) >= 2:
        out["fig5"] = (f"Fig. 5: bootstrap size (curious, τ = {FIG5_TAU:g})", [(f"{c.n_bootstrap}", c) for c in fig5])
    fig6 = sorted((c for c in cells if c.rule == "curious" and c.n_bootstrap == FIG6_NB), key=lambda c: c.tau)
    if len(fig6) >= 2:
        out["fig6"] = (f"Fig. 6: curiosity threshold τ (curious, n_bootstrap = {FIG6_NB})",
                       [(tau_label(c.tau), c) for c in fig6])
    others = [c for c in cells if c.rule != "curious"]
    if others:
        nbs = [c.n_bootstrap for c in others]
        nb = FIG6_NB if FIG6_NB in nbs else nbs[0]
        group = [c for c in cells if c.n_bootstrap == nb and (c.rule != "curious" or c.tau in (FIG5_TAU, math.inf))]
        if len(group) >= 2:
            out["rules"] = (f"Selection rules (n_bootstrap = {nb})",
                            [(cell_label(c).replace(f" nb={nb}", ""), c) for c in group])
    return out


def _md_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _miq(v: np.ndarray) -> str:
    """'median [q1, q3]' of scores, in percent (NaN left out; '–' when none is defined)."""
    if not np.isfinite(v).any():
        return "–"
    q1, med, q3 = np.nanpercentile(v, [25, 50, 75]) * 100
    return f"{med:.1f} [{q1:.1f}, {q3:.1f}]"


def _label_stats_md(stats: dict) -> str:
    """The label statistics of `curiojax.data.stats.label_stats`: traversable rate per action, per object
    kind and the flagged episodes as tables; any other entry is listed as it is."""
    out, rest = [], dict(stats)
    deg, rate = stats.get("actions_deg"), stats.get("traversable_rate")
    splits = stats.get("splits") if isinstance(stats.get("splits"), dict) else None
    if isinstance(rate, list):
        for k in ("actions_deg", "traversable_rate", "splits"):
            rest.pop(k, None)
        names = [f"{a} ({d:g}°)" if isinstance(d, (int, float)) else str(a)
                 for a, d in zip(range(len(rate)), deg if isinstance(deg, list) else [None] * len(rate))]
        cols = ["all poses"] + [f"{s}" for s in (splits or {})]
        rows = [[names[a], _fmt(rate[a])] + [_fmt(_at(v.get("traversable_rate"), a)) for v in (splits or {}).values()]
                for a in range(len(rate))]
        out.append("**Traversable rate per action**\n\n" + _md_table(["action"] + cols, rows))
    kinds = stats.get("per_kind")
    if isinstance(kinds, dict) and isinstance(kinds.get("kinds"), dict):
        rest.pop("per_kind")
        n = max((len(k.get("rate_by_action") or []) for k in kinds["kinds"].values()), default=0)
        rows = [[name, k.get("episodes"), k.get("traversable"), _fmt(k.get("rate"))]
                + [_fmt(_at(k.get("rate_by_action"), a)) for a in range(n)] for name, k in kinds["kinds"].items()]
        out.append("**Traversable rate per kind of the first object touched**\n\n"
                   + _md_table(["kind", "episodes", "traversable", "rate"] + [f"action {a}" for a in range(n)], rows))
    elif isinstance(kinds, dict) and kinds.get("available") is False:
        rest.pop("per_kind")
        out.append("Per object kind: not available in this dataset.\n")
    flagged = stats.get("flagged")
    if isinstance(flagged, dict) and flagged and all(isinstance(v, dict) for v in flagged.values()):
        rest.pop("flagged")
        cols = sorted({c for v in flagged.values() for c in v})
        out.append("**Flagged episodes**\n\n" + _md_table(["split"] + cols, [[s] + [_fmt(v.get(c, "")) for c in cols]
                                                                              for s, v in flagged.items()]))
    return "\n".join(out + [_generic_md(rest)] if rest else out)


def _at(v, i):
    return v[i] if isinstance(v, list) and i < len(v) else ""


def _generic_md(stats: dict) -> str:
    """Any JSON dict: scalars as a list, dicts and lists as tables."""
    out, scalars = [], []
    for k, v in stats.items():
        if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()):
            cols = sorted({c for x in v.values() for c in x})
            out.append(f"**{k}**\n\n" + _md_table([""] + cols, [[r] + [_fmt(x.get(c, "")) for c in cols]
                                                                 for r, x in v.items()]))
        elif isinstance(v, dict):
            out.append(f"**{k}**\n\n" + _md_table(["", "value"], [[r, _fmt(x)] for r, x in v.items()]))
        elif isinstance(v, list):
            out.append(f"**{k}**\n\n" + _md_table(["index", "value"], [[i, _fmt(x)] for i, x in enumerate(v)]))
        else:
            scalars.append(f"- {k}: {_fmt(v)}")
    return "\n".join(scalars) + ("\n\n" if scalars else "") + "\n".join(out)


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, list):
        return ", ".join(_fmt(v) for v in x)
    if isinstance(x, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in x.items())
    return "" if x is None else str(x)


def make_report(out_dir: str | Path, metric: str = "accuracy") -> list[Path]:
    """Write the figures, report.md and findings.json of a results folder; returns the files written.
    metric: the score the figures and the median tables show (METRICS); the findings test every one."""
    out = Path(out_dir)
    if metric not in METRICS:
        raise ConfigError(f"metric must be one of {', '.join(METRICS)} (got {metric!r})")
    if not (out / "results.csv").exists():
        raise ConfigError(f"{out} holds no results.csv (run `curiojax sweep` or `curiojax run` first)")
    res = Table(out / "results.csv", "checkpoint", metric)
    curves = Table(out / "curves.csv", "interactions", metric) if (out / "curves.csv").exists() else None
    written = []
    figs = figure_groups(res.cells)
    xlabels = dict(fig5="n_bootstrap", fig6="τ", rules="rule")
    for name, (title, groups) in figs.items():
        save_figure(plots.box_figure(res, title, groups, xlabels[name]), out / f"{name}.png")
        written.append(out / f"{name}.png")
    if curves is not None:
        save_figure(plots.curve_figure(curves, [cell_label(c) for c in curves.cells]), out / "curves.png")
        written.append(out / "curves.png")

    md = [f"# Sweep report: {out.name}\n"]
    meta = _read_json(out / "meta.json")
    conf = _read_json(out / "config.json")
    if conf:
        md.append(f"Configuration hash `{conf.get('hash')}`, data `{conf.get('data_id')}` (config.toml holds the file).")
    if meta:
        d, dev, tm = meta.get("data", {}), meta.get("device", {}), meta.get("timings", {})
        md.append(f"Data: {d.get('train')} training candidates, {d.get('test')} test samples, {d.get('features')} "
                  f"features, {d.get('actions')} actions; m = {meta.get('grid', {}).get('m')}. "
                  f"Device: {dev.get('device_kind')} ({dev.get('platform')}). Grid time: "
                  f"{sum(v for k, v in tm.get('parts_s', {}).items() if k.startswith('action')):.1f} s over the parts.")
    md.append(f"\nTest {METRIC_NAMES[metric]} in percent, as median [first quartile, third quartile] over the "
              f"{len(res.orderings)} orderings; pooled values first average each ordering over the "
              f"{len(res.actions)} action(s).\n")
    ceil = None
    if (out / "ceiling.csv").exists():
        with open(out / "ceiling.csv", newline="") as f:
            ceil = list(csv.DictReader(f))
    has_ceiling = bool(ceil) and [int(r["action"]) for r in ceil] == res.actions
    claims = findings.paper_claims(res.cells, res.at, has_ceiling)
    tested = {}
    majority = np.array([float(r.get("majority") or "nan") for r in ceil]) if has_ceiling else None
    for m, scores in res.scores.items():  # a ceiling without this metric's column: NaN, inconclusive
        ceiling = np.array([float(r.get(m) or "nan") for r in ceil]) if has_ceiling else None
        chance = 0.5 if m != "accuracy" else (majority if majority is not None and np.isfinite(majority).all()
                                               else None)
        tested[m] = findings.evaluate(scores, res.cells, res.at, ceiling, claims, chance)
    write_text_atomic(out / "findings.json", json.dumps(
        {"alpha": findings.ALPHA, "margin": findings.MARGIN, "orderings": len(res.orderings),
         "actions": res.actions, "metrics": tested}, indent=1) + "\n")
    tol = float((conf or {}).get("config", {}).get("learn", {}).get("tol", DEFAULT_TOL))
    md.append(_convergence_md(res, tol))
    md.append(_findings_md(tested, len(res.orderings)))

    pooled = res.pooled()
    for name, (title, groups) in figs.items():
        md.append(f"## {title}\n\n![{name}]({name}.png)\n")
        ci = {c: i for i, c in enumerate(res.cells)}
        md.append(_md_table([xlabels[name]] + [f"{c}th" for c in res.at],
                            [[g] + [_miq(pooled[ci[c], :, j]) for j in range(len(res.at))] for g, c in groups]))
    md.append("## All cells (pooled over actions)\n")
    rows = []
    for i, c in enumerate(res.cells):
        used = np.nanmedian(res.used[i], axis=(0, 1))
        rows.append([c.rule, c.n_bootstrap, tau_label(c.tau)] + [_miq(pooled[i, :, j]) for j in range(len(res.at))]
                    + [" / ".join(f"{u:.0f}" for u in used), f"{res.reached[i].mean():.2f}"])
    md.append(_md_table(["rule", "n_bootstrap", "τ"] + [f"{c}th" for c in res.at]
                        + ["candidates used (median)", "reached"], rows))
    if len(res.actions) > 1:
        j = len(res.at) - 1
        md.append(f"\n## Per action, {res.at[j]}th interaction (median [IQR])\n")
        md.append(_md_table(["cell"] + [f"action {a}" for a in res.actions],
                            [[cell_label(c)] + [_miq(res.acc[i, k, :, j]) for k in range(len(res.actions))]
                             for i, c in enumerate(res.cells)]))
    if ceil:
        md.append("\n## Ceiling: batch linear SVM on all training candidates\n")
        md.append("ReliefF on the whole pool picks the top-m features, and a batch solver of the learner's objective "
                  "is run on every candidate until its KKT violation is within tol (see "
                  "`curiojax.experiment.ceiling.batch_ceiling`).\n")
        has_major = all("majority" in r for r in ceil)
        has_viol = all("violation" in r for r in ceil)
        md.append(_md_table(["action", "test accuracy (%)", "train accuracy (%)", "features", "candidates", "converged"]
                            + (["violation"] if has_viol else [])
                            + (["always the commoner label (%)"] if has_major else []),
                            [[r["action"], f"{100 * float(r['accuracy']):.1f}", f"{100 * float(r['train_accuracy']):.1f}",
                              r["features"], r["candidates"], "yes" if r["converged"] == "1" else "**no**"]
                             + ([r["violation"]] if has_viol else [])
                             + ([f"{100 * float(r['majority']):.1f}"] if has_major else []) for r in ceil]))
        md.append(f"\nMean over actions: {100 * np.mean([float(r['accuracy']) for r in ceil]):.1f}%"
                  + (f"; always answering the training pool's commoner label scores "
                     f"{100 * np.mean([float(r['majority']) for r in ceil]):.1f}%: the floor a classifier must beat."
                     if has_major else ".") + "\n")
    stats = _read_json(out / "label_stats.json")
    if stats:
        md.append("\n## Label statistics of the dataset\n")
        md.append(_label_stats_md(stats))
    md.append("\n## Figures\n")
    md += [f"- [{p.name}]({p.name})" for p in written]
    write_text_atomic(out / "report.md", "\n".join(md) + "\n")
    return written + [out / "report.md", out / "findings.json"]


def _convergence_md(res: Table, tol: float) -> str:
    """The convergence section of report.md: per cell, the share of its scored models whose KKT
    violation is within tol, and the worst; cells with any model beyond it are flagged."""
    if np.isnan(res.violation).all():
        return ("## Convergence\n\nresults.csv has no `violation` column (a results folder of an older "
                "version): whether the models converged is unknown.\n")
    rows, flagged = [], []
    for i, c in enumerate(res.cells):
        v = res.violation[i]
        ok = float(np.mean(v <= tol))
        if ok < 1.0:
            flagged.append(cell_label(c))
        rows.append([cell_label(c), f"{100 * ok:.1f}", f"{np.nanmedian(v):.2g}", f"{np.nanmax(v):.2g}",
                     "yes" if ok == 1.0 else "**no**"])
    head = (f"## Convergence\n\nThe KKT violation of every scored model on the samples it had labelled (margin "
            f"units, results.csv's `violation`), against the solver's tolerance {tol:g}: a model beyond it has "
            f"not converged, and a verdict that rests on it measures the solver as well as the samples.\n")
    note = (f"\n**Not converged**: {', '.join(flagged)}.\n" if flagged else
            "\nEvery scored model converged.\n")
    return "\n".join([head, _md_table(["cell", "models within tol (%)", "median", "max", "converged"], rows), note])


def _findings_md(tested: dict, orderings: int) -> str:
    """The findings section of report.md: one verdict per claim and metric, then every comparison."""
    metrics = list(tested)
    if not any(tested.values()):
        return "## Findings\n\nNo claim of the paper can be tested with these cells.\n"
    md = [f"## Findings: the paper's claims, paired over the {orderings} orderings\n",
          f"Each comparison is the difference of two cells' test scores ordering by ordering (pooled: each "
          f"ordering averaged over the actions): its median with a 95% bootstrap interval, in points, and the "
          f"Wilcoxon signed-rank p. \"as good as\" allows a margin of {100 * findings.MARGIN:g} point; "
          f"verdicts at α = {findings.ALPHA}. Two learners both at chance (within that margin of the majority "
          f"rate in accuracy, of 0.5 in balanced accuracy and AUC) are inconclusive, whatever the test says "
          f"(`curiojax.experiment.findings`; every number in findings.json).\n"]
    names = [c["claim"] for c in tested[metrics[0]]]
    md.append(_md_table(["claim"] + [METRIC_NAMES[m] for m in metrics],
                        [[next(c["text"] for c in tested[metrics[0]] if c["claim"] == n)]
                         + [next(c["verdict"] for c in tested[m] if c["claim"] == n) for m in metrics] for n in names]))
    rows = []
    for i, n in enumerate(names):
        for j, comp in enumerate(tested[metrics[0]][i]["comparisons"]):
            label = f"{_cell_text(comp['a'])} − {comp['b'] if comp['b'] == 'ceiling' else _cell_text(comp['b'])}"
            cells = []
            for m in metrics:
                r = tested[m][i]["comparisons"][j]["pooled"]
                cells.append("–" if r["median"] is None else
                             f"{100 * r['median']:+.1f} [{100 * r['ci95'][0]:+.1f}, {100 * r['ci95'][1]:+.1f}], "
                             f"p = {r['p']:.3g}, n = {r['orderings']}, {r['verdict']}"
                             + (" (both at chance)" if r.get("at_chance") else ""))
            rows.append([n, label, comp["checkpoint"], comp["kind"]] + cells)
    md.append("\n" + _md_table(["claim", "comparison", "at", "kind"] + [METRIC_NAMES[m] for m in metrics], rows))
    return "\n".join(md)


def _cell_text(c: dict) -> str:
    tau = "none" if c["tau"] == "inf" else f"{c['tau']:g}"
    return f"{c['rule']} n_b={c['n_bootstrap']} τ={tau}"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
