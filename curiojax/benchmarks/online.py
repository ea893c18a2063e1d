"""`curiojax bench online`: the online SVM against batch SVMs trained on exactly the samples it labelled.

The grid (`grid.run_grid`) runs two cells on every (action, ordering): ("curious", n_bootstrap, inf),
which by its k-th interaction (bootstrap included) has labelled exactly the first k candidates of its
ordering, and ("curious", n_bootstrap, 0.5), the curious learner, beside it. At each checkpoint k the
tau = inf model is held against two batch SVMs fit on those k samples (`grid.ordering_permutations`),
restricted to the same ReliefF features (`GridResult.selected`), scaled as the grid scales them
(`pool_stats`, `scale_stats`) and scored on the same test set:

  linear_svc: LinearSVC(loss="hinge", C, tol=1e-5, max_iter=100000), liblinear's dual coordinate
              descent; the bias regularised as a weight on a constant feature 1 (intercept_scaling = 1);
  svc:        SVC(kernel="linear", C, tol=1e-4), libsvm's SMO; the bias free (as LASVM).

C is the learner's (`SVMConfig.C`). A training set of one class (liblinear and libsvm refuse it): the
reference predicts that class. Differences are online(tau = inf) - reference, paired over the
(action, ordering) runs: mean, median and a 95% Student t interval of the mean (n - 1 degrees of
freedom; none with one pair). The target: |mean difference| <= 1 point (0.01) against the better
reference (higher mean accuracy) at every checkpoint. Accuracies are fractions of the test set.

Data: `--dataset FILE.npz`, what `curiojax sweep --dataset` reads, or `--public NAME`, scikit-learn's
bundled sets in their raw units (no network): breast_cancer (569 x 30, features up to ~4e3) or digits
(1797 x 64 pixel counts 0..16, label digit >= 5), split 60/40 into pool and test, stratified, seed 0.
Writes out_dir/online-<tag or dataset stem>-<platform>.json; prints a table.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shlex
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from curiojax.data import file as datafile
from curiojax.data.file import LearnData, dataset_from_arrays
from curiojax.infra.errors import ConfigError, check
from curiojax.infra.io import PACKAGES, device_info, package_versions, write_text_atomic
from curiojax.learning import grid, learner
from curiojax.learning.grid_config import Cell, GridConfig, SCALINGS
from curiojax.learning.scaling import pool_stats, scale_stats

PUBLIC = ("breast_cancer", "digits")
TEST_FRACTION, SPLIT_SEED = 0.4, 0
KEY = 0                        # the grid's PRNG key: jax.random.key(KEY)
CURIOUS_TAU = 0.5
ORDERINGS, QUICK_ORDERINGS = 6, 2
DEFAULTS = {"file": dict(n_bootstrap=50, checkpoints=(100, 250, 400)),
            "public": dict(n_bootstrap=25, checkpoints=(50, 100, 200))}
TARGET = 0.01                  # |mean online - better reference| at every checkpoint (1 point)
REFERENCES = ("linear_svc", "svc")
LINEAR_SVC = dict(loss="hinge", tol=1e-5, max_iter=100_000, dual=True, random_state=0)  # dual: hinge has no primal
SVC_ARGS = dict(kernel="linear", tol=1e-4)
REFERENCE_TEXT = {
    "linear_svc": "sklearn.svm.LinearSVC(loss='hinge', C=C, tol=1e-5, max_iter=100000, dual=True, random_state=0): "
                  "bias regularised (intercept_scaling=1)",
    "svc": "sklearn.svm.SVC(kernel='linear', C=C, tol=1e-4): bias free (libsvm, as LASVM)"}


@dataclasses.dataclass(frozen=True)
class Source:
    """Where the data came from. kind: "file" or "public"; name: the path or the public set's name;
    stem: the JSON file name's part; split: how a public set was split (None for a file)."""

    kind: str
    name: str
    stem: str
    split: str | None = None


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Test accuracies (fractions), each (A, O, K): actions, orderings, checkpoints.

    online_inf, online_curious: the grid's tau = inf and tau = 0.5 models at interaction k.
    online_violation: (A, O, K) the tau = inf model's KKT violation (margin units, `learner.violation`).
    curious_reached: (A, O, K) bool the tau = 0.5 run reached interaction k (else its final model).
    labelled_first_k: (A, O, K) bool the tau = inf run had used exactly k candidates at interaction k,
    i.e. its labelled set is its ordering's first k (what the references are fit on).
    linear_svc, svc: the references. linear_svc_converged, svc_converged: (A, O, K) bool the solver
    stopped on its tolerance, not its iteration cap. one_class: (A, O, K) bool the k samples had one class.
    checkpoints: (K,) the interaction counts k. orders: (O, n) int32 the orderings (stream order).
    selected: (A, O, m) int32 ReliefF's features of each run. seconds: wall time of the grid (compile
    included) and of the references."""

    online_inf: np.ndarray
    online_violation: np.ndarray
    online_curious: np.ndarray
    curious_reached: np.ndarray
    labelled_first_k: np.ndarray
    linear_svc: np.ndarray
    svc: np.ndarray
    linear_svc_converged: np.ndarray
    svc_converged: np.ndarray
    one_class: np.ndarray
    checkpoints: tuple[int, ...]
    orders: np.ndarray
    selected: np.ndarray
    seconds: dict


@dataclasses.dataclass(frozen=True)
class PairedDifference:
    """online(tau = inf) - reference over paired runs (accuracy fractions): mean, median, the 95% Student
    t interval of the mean (None with one pair), and the number of pairs."""

    mean: float
    median: float
    ci95_low: float | None
    ci95_high: float | None
    pairs: int


def _sklearn():
    try:
        import sklearn  # noqa: F401
    except ImportError:
        raise ConfigError("bench online needs scikit-learn (the project's `test` extra: "
                          "pip install -e '.[test]')") from None


# ----------------------------------------------------------------------------------------------
# Data and configuration

def load_file(path: str | Path) -> LearnData:
    """A `curiojax sweep --dataset` npz: a user's X_train, y_train, X_test, y_test, or a `curiojax data`
    file; read as `prepare.user_data` reads it (one-line ConfigError for a missing or bad file)."""
    arrays = datafile.read_npz(path, "--dataset")
    if "format" in arrays:
        return dataset_from_arrays(arrays, Path(path)).learn_data()
    return datafile.check_learn_arrays(arrays, path)


def load_public(name: str) -> LearnData:
    """scikit-learn's bundled `name` (PUBLIC) in its raw units, one action, split stratified into pool
    (60%) and test (40%) with seed SPLIT_SEED."""
    from sklearn import datasets
    from sklearn.model_selection import train_test_split
    if name == "breast_cancer":
        X, y = datasets.load_breast_cancer(return_X_y=True)
    else:
        X, digit = datasets.load_digits(return_X_y=True)
        y = digit >= 5
    y = y.astype(np.int32)
    Xp, Xt, yp, yt = train_test_split(X, y, test_size=TEST_FRACTION, random_state=SPLIT_SEED, stratify=y)
    return LearnData.create(Xp, yp, Xt, yt)


def grid_config(n: int, d: int, n_bootstrap: int, orderings: int, checkpoints: tuple[int, ...],
                scaling: str | None = None, bias: str | None = None) -> GridConfig:
    """The benchmark's grid: cells (curious, n_bootstrap, inf) and (curious, n_bootstrap, 0.5), all
    actions, n_select = min(2500, d), GridConfig's other defaults; scaling / bias replace GridConfig's and
    SVMConfig's where given. Checks every argument (one-line ConfigError naming its flag)."""
    check(isinstance(orderings, int) and orderings >= 1, "--orderings", "an integer >= 1", orderings)
    check(isinstance(n_bootstrap, int) and 1 <= n_bootstrap < n, "--n-bootstrap",
          f"an integer in 1..{n - 1} (the pool has {n} candidates)", n_bootstrap)
    # below n_bootstrap a checkpoint holds the bootstrap model, fit on n_bootstrap samples, not k
    check(len(checkpoints) >= 1 and all(n_bootstrap <= int(k) <= n for k in checkpoints), "--checkpoints",
          f"interaction counts in {n_bootstrap}..{n} (--n-bootstrap .. the pool's {n} candidates)", list(checkpoints))
    cfg = GridConfig(cells=(Cell("curious", n_bootstrap, math.inf), Cell("curious", n_bootstrap, CURIOUS_TAU)),
                     orderings=orderings, n_select=min(2500, d),
                     checkpoints=tuple(sorted({int(k) for k in checkpoints})))
    if scaling is not None:
        check(scaling in SCALINGS, "--scaling", f"one of {', '.join(SCALINGS)}", scaling)
        cfg = dataclasses.replace(cfg, scaling=scaling)
    if bias is not None:
        check(bias in learner.BIASES, "--bias", f"one of {', '.join(learner.BIASES)}", bias)
        cfg = dataclasses.replace(cfg, svm=dataclasses.replace(cfg.svm, bias=bias))
    return cfg


def default_checkpoints(kind: str, n_bootstrap: int, n: int) -> tuple[int, ...]:
    """DEFAULTS' checkpoints clipped into n_bootstrap..n (the pool size)."""
    return tuple(sorted({min(max(int(k), n_bootstrap), n) for k in DEFAULTS[kind]["checkpoints"]}))


# ----------------------------------------------------------------------------------------------
# The comparison

def _fit_reference(name: str, Z: np.ndarray, y: np.ndarray, Zt: np.ndarray, C: float) -> tuple[np.ndarray, bool]:
    """Test predictions (n_test,) of reference `name` fit on Z (k, m), y (k,); and whether it converged.
    One class in y: that class everywhere (liblinear and libsvm refuse such a set)."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.svm import SVC, LinearSVC
    if np.unique(y).size == 1:
        return np.full(len(Zt), y[0]), True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)   # recorded as *_converged instead
        if name == "linear_svc":
            model = LinearSVC(C=C, **LINEAR_SVC).fit(Z, y)
            converged = int(np.max(model.n_iter_)) < LINEAR_SVC["max_iter"]
        else:
            model = SVC(C=C, **SVC_ARGS).fit(Z, y)
            converged = int(model.fit_status_) == 0
    return model.predict(Zt), converged


def reference_features(data: LearnData, cfg: GridConfig, order: np.ndarray, idx: np.ndarray,
                       pool: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The pool's and the test set's features as the grid's run of this ordering (order (n,)) sees them:
    the selected idx (m,), (x - offset) / scale per `cfg.scaling`; (n, m) and (n_test, m) float32.
    pool: `pool_stats` of the whole pool, (d,) each."""
    X, Xt = np.asarray(data.X_train), np.asarray(data.X_test)
    if cfg.scaling == "bootstrap":   # the bootstrap set's own mean and std, as the grid takes them
        nb = cfg.bootstrap_sizes[0]
        offset, scale = (np.asarray(v) for v in scale_stats(data.X_train[order[:nb]][:, idx], "bootstrap"))
    else:
        offset, scale = pool[0][idx], pool[1][idx]
    return (X[:, idx] - offset) / scale, (Xt[:, idx] - offset) / scale


def compare(data: LearnData, cfg: GridConfig, key: jax.Array) -> Comparison:
    """Runs the grid of `cfg` (cells: tau = inf first, then tau = 0.5; one n_bootstrap; checkpoints all
    at or above it) and fits the references on each (action, ordering, checkpoint)'s first k samples."""
    _sklearn()
    inf_cell = next(i for i, c in enumerate(cfg.cells) if math.isinf(c.tau))
    cur_cell = next(i for i, c in enumerate(cfg.cells) if not math.isinf(c.tau))
    ks = tuple(cfg.checkpoints)
    q = [cfg.score_at.index(k) for k in ks]
    t0 = time.perf_counter()
    res = jax.block_until_ready(grid.run_grid(data, cfg, key))
    t_grid = time.perf_counter() - t0
    n = data.X_train.shape[0]
    orders = np.asarray(grid.ordering_permutations(key, cfg.orderings, n))
    selected = np.asarray(res.selected)[:, :, 0]                                   # one n_bootstrap: U = 1
    at_k = lambda x, cell: np.asarray(x)[:, :, cell][..., q]   # noqa: E731  (A, O, K) of one cell
    acc = np.asarray(res.accuracy, np.float64)
    A, O, K = data.y_train.shape[0], cfg.orderings, len(ks)
    Y, Yt = np.asarray(data.y_train), np.asarray(data.y_test)
    pool = tuple(np.asarray(v) for v in pool_stats(data.X_train, cfg.scaling))
    out = {f: np.zeros((A, O, K)) for f in REFERENCES}
    conv = {f: np.ones((A, O, K), bool) for f in REFERENCES}
    one_class = np.zeros((A, O, K), bool)
    t0 = time.perf_counter()
    for a in range(A):
        for o in range(O):
            Z, Zt = reference_features(data, cfg, orders[o], selected[a, o], pool)
            for j, k in enumerate(ks):
                rows = orders[o, :k]
                one_class[a, o, j] = np.unique(Y[a, rows]).size == 1
                for f in REFERENCES:
                    pred, conv[f][a, o, j] = _fit_reference(f, Z[rows], Y[a, rows], Zt, cfg.svm.C)
                    out[f][a, o, j] = np.mean(pred == Yt[a])
    t_ref = time.perf_counter() - t0
    return Comparison(
        online_inf=at_k(acc, inf_cell), online_violation=at_k(res.violation, inf_cell),
        online_curious=at_k(acc, cur_cell),
        curious_reached=at_k(res.reached, cur_cell),
        labelled_first_k=(at_k(res.consumed, inf_cell) == np.asarray(ks)) & at_k(res.reached, inf_cell),
        linear_svc=out["linear_svc"], svc=out["svc"], linear_svc_converged=conv["linear_svc"],
        svc_converged=conv["svc"], one_class=one_class, checkpoints=ks, orders=orders, selected=selected,
        seconds=dict(grid_s=t_grid, references_s=t_ref))


def paired_difference(diff: np.ndarray) -> PairedDifference:
    """Statistics of paired differences diff (any shape, one per pair)."""
    d = np.asarray(diff, np.float64).ravel()
    mean, lo, hi = float(d.mean()), None, None
    if d.size > 1:
        from scipy import stats   # scikit-learn's dependency
        half = float(stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size))
        lo, hi = mean - half, mean + half
    return PairedDifference(mean=mean, median=float(np.median(d)), ci95_low=lo, ci95_high=hi, pairs=int(d.size))


def checkpoint_rows(cmp: Comparison, actions: list[int], tol: float) -> list[dict]:
    """Per checkpoint, pooled over `actions` and the orderings: mean accuracies, the online models' KKT
    violations (converged: <= tol), the paired differences against each reference, the better reference
    and whether the target holds against it."""
    rows = []
    for j, k in enumerate(cmp.checkpoints):
        at = lambda x: np.asarray(x)[actions, :, j]   # noqa: E731  (len(actions), O)
        mean = {f: float(at(getattr(cmp, f)).mean()) for f in REFERENCES}
        better = max(REFERENCES, key=lambda f: mean[f])
        diff = {f: paired_difference(at(cmp.online_inf) - at(getattr(cmp, f))) for f in REFERENCES}
        rows.append(dict(
            k=int(k), online_inf=float(at(cmp.online_inf).mean()), online_curious=float(at(cmp.online_curious).mean()),
            online_violation_median=float(np.median(at(cmp.online_violation))),
            online_violation_max=float(at(cmp.online_violation).max()),
            online_converged_fraction=float((at(cmp.online_violation) <= tol).mean()),
            online_curious_reached_fraction=float(at(cmp.curious_reached).mean()),
            **{f: mean[f] for f in REFERENCES},
            **{f"{f}_converged_fraction": float(at(getattr(cmp, f"{f}_converged")).mean()) for f in REFERENCES},
            one_class_fraction=float(at(cmp.one_class).mean()),
            difference={f: dataclasses.asdict(d) for f, d in diff.items()},
            better_reference=better,
            # 1e-9: the accuracies are float32 fractions of the test set
            target_met=bool(abs(diff[better].mean) <= TARGET + 1e-9)))
    return rows


def command_line(source: Source, cfg: GridConfig, bias: str | None, out_dir: str, tag: str | None) -> str:
    """The `curiojax bench online` command that repeats this run, every setting spelt out."""
    args = ["curiojax", "bench", "online", f"--{'dataset' if source.kind == 'file' else 'public'}", source.name,
            "--orderings", str(cfg.orderings), "--n-bootstrap", str(cfg.cells[0].n_bootstrap),
            "--checkpoints", *map(str, cfg.checkpoints), "--scaling", cfg.scaling]
    args += ["--bias", bias] if bias is not None else []
    args += ["--out-dir", str(out_dir)] + (["--tag", tag] if tag else [])
    return shlex.join(args)


def report(cmp: Comparison, data: LearnData, cfg: GridConfig, source: Source, command: str) -> dict:
    """The JSON record of one comparison (see the module docstring)."""
    rows = checkpoint_rows(cmp, list(range(cmp.online_inf.shape[0])), cfg.svm.tol)
    per_action = []
    for a in range(cmp.online_inf.shape[0]):
        r = checkpoint_rows(cmp, [a], cfg.svm.tol)
        per_action.append(dict(action=a, checkpoints=r, target_met=all(x["target_met"] for x in r)))
    pairs = {f: np.round(getattr(cmp, f), 6).tolist()
             for f in ("online_inf", "online_violation", "online_curious", *REFERENCES)}
    (n, d), n_test = data.X_train.shape, data.X_test.shape[0]
    return dict(
        benchmark="online", command=command, device=device_info(),
        packages=package_versions(PACKAGES + ("scikit-learn", "scipy")),
        data=dict(dataclasses.asdict(source), n_pool=n, n_test=n_test, features=d, actions=int(data.y_train.shape[0])),
        grid=dict(cells=[dict(rule=c.rule, n_bootstrap=c.n_bootstrap, tau="inf" if math.isinf(c.tau) else c.tau)
                         for c in cfg.cells],
                  orderings=cfg.orderings, checkpoints=list(cfg.checkpoints), n_select=cfg.n_select,
                  neighbours=cfg.neighbours, scaling=cfg.scaling, svm=dataclasses.asdict(cfg.svm), key=KEY),
        references=REFERENCE_TEXT, one_class_rule="a training set of one class: the reference predicts that class",
        difference="online(tau=inf) - reference, paired over (action, ordering); accuracy fractions",
        interval="95% Student t interval of the mean over the pairs (n - 1 degrees of freedom); null with one pair",
        target=f"|mean difference| <= {TARGET} (1 point) against the better reference, at every checkpoint",
        target_met=all(r["target_met"] for r in rows),
        # the learner changes often: which source of it (and of the grid) gave these numbers
        source_sha256={m.__name__: hashlib.sha256(Path(m.__file__).read_bytes()).hexdigest()[:16]
                       for m in (learner, grid)},
        labelled_first_k=bool(cmp.labelled_first_k.all()),
        checkpoints=rows, per_action=per_action, pairs=dict(axes="(action, ordering, checkpoint)", **pairs),
        seconds=cmp.seconds)


def _table(out: dict) -> str:
    pct = lambda x: f"{100 * x:6.2f}"   # noqa: E731
    def ci(d):
        if d["ci95_low"] is None:
            return f"{100 * d['mean']:+6.2f}"
        return f"{100 * d['mean']:+6.2f} [{100 * d['ci95_low']:+6.2f}, {100 * d['ci95_high']:+6.2f}]"
    g, src = out["grid"], out["data"]
    lines = [f"{src['name']}: pool {src['n_pool']}, test {src['n_test']}, d {src['features']}, m {g['n_select']}, "
             f"{src['actions']} action(s) x {g['orderings']} orderings, n_bootstrap {g['cells'][0]['n_bootstrap']}, "
             f"scaling {g['scaling']}, bias {g['svm'].get('bias', '-')}; accuracy %, differences in points",
             f"{'k':>5} {'inf':>6} {'0.5':>6} {'LinSVC':>6} {'SVC':>6}  {'inf-LinSVC [95% t]':<24} "
             f"{'inf-SVC [95% t]':<24} target  violation (median / max, converged %)"]
    for r in out["checkpoints"]:
        dl, ds = r["difference"]["linear_svc"], r["difference"]["svc"]
        lines.append(f"{r['k']:>5} {pct(r['online_inf'])} {pct(r['online_curious'])} {pct(r['linear_svc'])} "
                     f"{pct(r['svc'])}  {ci(dl):<24} {ci(ds):<24} {'met' if r['target_met'] else 'missed':<7} "
                     f"{r['online_violation_median']:.2g} / {r['online_violation_max']:.2g}, "
                     f"{100 * r['online_converged_fraction']:.0f}%")
    lines.append(f"target (|mean| <= 1 point vs the better reference at every k): "
                 f"{'met' if out['target_met'] else 'missed'}; tau=inf labelled the first k: {out['labelled_first_k']}")
    return "\n".join(lines)


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None, dataset: str | None = None,
        public: str | None = None, orderings: int | None = None, n_bootstrap: int | None = None,
        checkpoints: list[int] | None = None, scaling: str | None = None, bias: str | None = None) -> int:
    """The comparison on --dataset or --public (exactly one); writes
    out_dir/online-<tag or dataset stem>-<platform>.json. quick: QUICK_ORDERINGS orderings by default."""
    check((dataset is None) != (public is None), "--dataset / --public",
          f"exactly one of the two (--dataset FILE.npz or --public {'|'.join(PUBLIC)})",
          "both" if dataset is not None else "neither")
    if public is not None:
        check(public in PUBLIC, "--public", f"one of {', '.join(PUBLIC)}", public)
    _sklearn()
    if dataset is not None:
        source = Source("file", str(dataset), Path(dataset).stem)
        data = load_file(dataset)
    else:
        source = Source("public", public, public, split=f"stratified {1 - TEST_FRACTION:.0%} pool / "
                                                        f"{TEST_FRACTION:.0%} test, seed {SPLIT_SEED}")
        data = load_public(public)
    n, d = data.X_train.shape
    defaults = DEFAULTS[source.kind]
    nb = defaults["n_bootstrap"] if n_bootstrap is None else n_bootstrap
    if n_bootstrap is None:
        nb = min(nb, n - 1)
    ks = default_checkpoints(source.kind, nb, n) if checkpoints is None else tuple(checkpoints)
    cfg = grid_config(n, d, nb, (QUICK_ORDERINGS if quick else ORDERINGS) if orderings is None else orderings,
                      ks, scaling, bias)
    cmp = compare(data, cfg, jax.random.key(KEY))
    out = report(cmp, data, cfg, source, command_line(source, cfg, bias, out_dir, tag))
    path = Path(out_dir) / f"online-{tag or source.stem}-{out['device']['platform']}.json"
    write_text_atomic(path, json.dumps(out, indent=1) + "\n")
    print(_table(out))
    print(f"wrote {path}")
    return 0
