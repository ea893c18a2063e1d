"""ReliefF on a dataset's whole training pool (the batch ceiling's feature selection), today's code beside a
baseline revision's, in one run: seconds (compilation included, as the ceiling pays it), the largest weight
difference and whether each action's top-m features are the same set.

    python bench/relief_speed.py DATASET.npz [--config sweeps/paper.toml] [--baseline REV] [--json FILE]

The baseline's ReliefF module is read from git (`git show REV:curiojax/learning/relief.py`, or
`curiojax/relief.py` before the stage folders) and imported on its own. Writes results/bench/relief-<config name>-<platform>.json.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.data.file import load_dataset
from curiojax.experiment import config
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.learning import relief

BASELINE = "d9ae025"   # the last revision whose ReliefF contracted every sample's differences to the whole set


def _baseline(rev: str):
    for where in ("curiojax/learning/relief.py", "curiojax/relief.py"):
        got = subprocess.run(["git", "show", f"{rev}:{where}"], capture_output=True, text=True)
        if got.returncode == 0:
            break
    got.check_returncode()
    src = got.stdout
    path = Path(tempfile.mkdtemp()) / "relief_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("relief_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _timed(mod, X, Y, k):
    f = jax.jit(jax.vmap(lambda y, X: mod.relieff_weights(X, y, None, k), in_axes=(0, None)))
    t = time.perf_counter()
    w = np.asarray(f(Y, X).block_until_ready())
    return w, time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--config", default="sweeps/paper.toml")
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--json")
    args = ap.parse_args()
    cfg = config.load(args.config)
    data = load_dataset(args.dataset).learn_data()
    X, Y = jnp.asarray(data.X_train), jnp.asarray(data.y_train)
    k, m = cfg.learn.neighbours, min(cfg.learn.n_select, X.shape[1])
    w_new, s_new = _timed(relief, X, Y, k)
    w_old, s_old = _timed(_baseline(args.baseline), X, Y, k)
    top = lambda w: np.asarray(jax.lax.top_k(jnp.asarray(w), m)[1])
    same = [bool(set(top(w_new[a]).tolist()) == set(top(w_old[a]).tolist())) for a in range(len(w_new))]
    overlap = [len(set(top(w_new[a]).tolist()) & set(top(w_old[a]).tolist())) for a in range(len(w_new))]
    info = device_info()
    out = {"benchmark": "relief", "dataset": args.dataset, "config": args.config, "device": info,
           "n": int(X.shape[0]), "d": int(X.shape[1]), "actions": int(Y.shape[0]), "k": k, "m": m,
           "seconds": {"today": round(s_new, 2), "baseline": round(s_old, 2)}, "baseline": args.baseline,
           "speedup": round(s_old / s_new, 2),
           "max_abs_weight_difference": float(np.abs(w_new - w_old).max()),
           "max_abs_weight": float(np.abs(w_old).max()),
           "same_top_m": same, "top_m_overlap": overlap}
    path = Path(args.json or f"results/bench/relief-{cfg.name}-{info['platform']}.json")
    write_text_atomic(path, json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "device"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
