"""The controller's affordance classifiers: one linear SVM per action, each on its own selected features.

`train_classifiers(dataset, key, ...) -> (Classifiers, info)` trains them on a training pool X_train (n, F),
y_train (A, n) in {0, 1} as the paper and `grid` do: a random ordering of the pool; ReliefF (k = neighbours)
on its first n_bootstrap samples picks the top m features per action; the features are scaled as
`grid_config.GridConfig.scaling` says (`scaling.scale_stats`); the online SVM with the curiosity band runs over the rest
of the ordering (`fit_online`, which stops at the budget).
`Classifiers.decision(x)` maps one feature vector (F,) to (A,) decision values (margin units); an action is
afforded when its value is > 0 (the learner's convention: traversable = 1 = the positive side).
`save_classifiers` / `load_classifiers` keep them in a pickle-free npz (CLASSIFIERS_FILE).

Design: each classifier carries its feature indices and scaling (index, mean, std, w, b), so that the
controller needs nothing but the raw features of a scan, and the five arrays are the whole file.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.infra.errors import ConfigError, check
from curiojax.infra.io import savez_atomic
from curiojax.learning import learner, relief
from curiojax.learning.grid_config import GridConfig, SCALINGS
from curiojax.learning.scaling import scale_stats
from curiojax.learning.stream import fit_online

CLASSIFIERS_FILE = "classifiers.npz"
CLASSIFIERS_FORMAT = "curiojax-classifiers/1"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Classifiers:
    """One linear classifier per action, on its own selected features (A actions, m features each).

    index: (A, m) int32 feature indices into the (F,) feature vector. mean, std: (A, m) float32 the
    standardisation of those features (std >= 1e-6 or 1). w: (A, m) float32, b: (A,) float32: the primal
    SVM. An action is afforded when `decision(x) > 0`.
    """

    index: jax.Array
    mean: jax.Array
    std: jax.Array
    w: jax.Array
    b: jax.Array

    def decision(self, x: jax.Array) -> jax.Array:
        """(A,) decision values f(x) of a feature vector x (F,) (margin units)."""
        z = (x[self.index] - self.mean) / self.std
        return jnp.sum(z * self.w, axis=-1) + self.b

    @property
    def n_actions(self) -> int:
        return self.index.shape[0]


def train_classifiers(dataset, key: jax.Array, n_bootstrap: int = 50, tau: float = 0.5, rule: str = "curious",
                      budget: int | None = None, n_select: int = 2500, neighbours: int = 10,
                      svm: learner.SVMConfig = learner.SVMConfig(),
                      scaling: str = GridConfig.scaling) -> tuple[Classifiers, dict]:
    """Trains one classifier per action on a dataset's training pool, as in the paper.

    dataset: anything with X_train (n, F) and y_train (A, n) in {0, 1} (`file.Dataset`, `file.LearnData`).
    key: the pool's ordering (shared by the actions, as in `grid`) and the learner's draws.
    n_bootstrap: labelled before the stream; ReliefF runs on them. tau: curiosity threshold (margin units;
    inf: interact with every candidate). rule: `learner.RULES`. budget: stop after this many interactions
    (bootstrap included; None: the whole pool). The paper's controller: tau = 0.5, n_bootstrap = 50; the
    no-curiosity baseline: tau = inf, budget = 400. n_select: m, clipped to F. neighbours: ReliefF's k.
    scaling: as `grid_config.GridConfig.scaling` ("none": mean 0 and std 1 in the Classifiers).

    Returns the Classifiers and a JSON-ready dict of how they were trained (interactions per action,
    whether the budget was reached).
    """
    X = np.asarray(dataset.X_train, np.float32)
    y = np.atleast_2d(np.asarray(dataset.y_train)).astype(np.int32)
    n, d = X.shape
    check(y.shape[1:] == (n,), "y_train", f"of shape (A, {n})", y.shape)
    check(isinstance(n_bootstrap, int) and 2 <= n_bootstrap < n, "n_bootstrap",
          f"an integer in 2..{n - 1} (the pool has {n} candidates)", n_bootstrap)
    check(float(tau) >= 0, "tau", "in [0, inf]", tau)
    check(rule in learner.RULES, "rule", f"one of {sorted(learner.RULES)}", rule)
    check(scaling in SCALINGS, "scaling", f"one of {', '.join(SCALINGS)}", scaling)
    check(budget is None or (isinstance(budget, int) and budget >= 1), "budget", "None or an integer >= 1", budget)
    m = min(int(n_select), d)
    k_perm, k_learn = jax.random.split(key)
    perm = np.asarray(jax.random.permutation(k_perm, n))
    Xp, yp = X[perm], y[:, perm]
    out = {f: [] for f in ("index", "mean", "std", "w", "b")}
    # "relief_k" is the key earlier runs' compare.json and metrics.json hold
    info = {"n_bootstrap": n_bootstrap, "tau": "inf" if math.isinf(tau) else float(tau), "rule": rule,
            "budget": budget, "n_select": m, "relief_k": neighbours, "C": svm.C, "bias": svm.bias,
            "scaling": scaling, "pool": n, "interactions": [],
            "budget_reached": []}
    for a in range(y.shape[0]):
        top = np.asarray(_relief_top(jnp.asarray(Xp[:n_bootstrap]), jnp.asarray(yp[a, :n_bootstrap]), neighbours, m))
        Z = Xp[:, top]
        boot = (np.arange(n) < n_bootstrap).astype(np.float32) / n_bootstrap
        mu, sd = scale_stats(Z, scaling, boot, xp=np)
        Zs = (Z - mu) / sd
        ckpt = None if budget is None else (budget,)
        w, b, res = fit_online(Zs, yp[a], n_bootstrap, tau, rule, jax.random.fold_in(k_learn, a), ckpt, svm)
        if budget is not None:  # the model when the budget-th interaction was learnt (or the final one)
            info["budget_reached"].append(bool(res.reached[0, 0]))
        info["interactions"].append(int(res.interactions[0]))
        for f, v in (("index", top), ("mean", mu), ("std", sd), ("w", w), ("b", b)):
            out[f].append(np.asarray(v))
    c = Classifiers(index=jnp.asarray(np.stack(out["index"]), jnp.int32),
                    mean=jnp.asarray(np.stack(out["mean"]), jnp.float32),
                    std=jnp.asarray(np.stack(out["std"]), jnp.float32),
                    w=jnp.asarray(np.stack(out["w"]), jnp.float32), b=jnp.asarray(np.stack(out["b"]), jnp.float32))
    return c, info


@functools.partial(jax.jit, static_argnums=(2, 3))
def _relief_top(X, y, k, m):
    return relief.top_features(relief.relieff_weights(X, y, None, k), m)


def save_classifiers(classifiers: Classifiers, directory: str | Path, info: dict | None = None,
                     n_feature: int | None = None) -> Path:
    """Writes `directory/classifiers.npz` (no pickles): index, mean, std, w, b, format, info_json."""
    c = jax.tree.map(np.asarray, classifiers)
    return savez_atomic(Path(directory) / CLASSIFIERS_FILE, format=np.array(CLASSIFIERS_FORMAT),
                        index=c.index.astype(np.int32), mean=c.mean.astype(np.float32),
                        std=c.std.astype(np.float32), w=c.w.astype(np.float32), b=c.b.astype(np.float32),
                        n_features=np.int64(-1 if n_feature is None else n_feature),
                        info_json=np.array(json.dumps(info or {}, sort_keys=True)))


def load_classifiers(directory: str | Path) -> tuple[Classifiers, dict]:
    """Reads `directory/classifiers.npz` of `save_classifiers`; ConfigError (one line) if it is missing,
    unreadable or malformed."""
    path = Path(directory) / CLASSIFIERS_FILE
    try:
        f = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--classifiers: {path} could not be read as npz ({e.__class__.__name__}); "
                          f"write one with `curiojax wander --out DIR` (then pass DIR/classifiers/curious)") from None
    with f:
        missing = [k for k in ("format", "index", "mean", "std", "w", "b") if k not in f.files]
        check(not missing, f"--classifiers {path}", "a file of save_classifiers", f"missing {missing}")
        check(str(f["format"]) == CLASSIFIERS_FORMAT, f"--classifiers {path} format", repr(CLASSIFIERS_FORMAT),
              str(f["format"]))
        a, m = f["index"].shape
        for k in ("mean", "std", "w"):
            check(f[k].shape == (a, m), f"--classifiers {path}: {k}", f"of shape ({a}, {m})", f[k].shape)
        check(f["b"].shape == (a,), f"--classifiers {path}: b", f"of shape ({a},)", f["b"].shape)
        c = Classifiers(index=jnp.asarray(f["index"], jnp.int32), mean=jnp.asarray(f["mean"]),
                        std=jnp.asarray(f["std"]), w=jnp.asarray(f["w"]), b=jnp.asarray(f["b"]))
        info = json.loads(str(f["info_json"])) if "info_json" in f.files else {}
        info["n_features"] = int(f["n_features"]) if "n_features" in f.files else -1
    return c, info
