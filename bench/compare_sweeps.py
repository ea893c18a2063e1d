"""Entry-by-entry comparison of two sweep folders' results.csv and curves.csv (JSON on stdout):

    python bench/compare_sweeps.py OLD_DIR NEW_DIR

For each score, how many entries changed, by how much at most and on average, and which cells.
"""
import csv, json, sys

import numpy as np
def rows(p):
    with open(p) as f:
        return list(csv.DictReader(f))
out = {}
a_dir, b_dir = sys.argv[1], sys.argv[2]
for table, keys in (("results.csv", ("action", "ordering", "rule", "tau", "n_bootstrap", "checkpoint")),
                    ("curves.csv", ("action", "ordering", "rule", "tau", "n_bootstrap", "interactions"))):
    A = {tuple(r[k] for k in keys): r for r in rows(f"{a_dir}/{table}")}
    B = {tuple(r[k] for k in keys): r for r in rows(f"{b_dir}/{table}")}
    assert A.keys() == B.keys(), table
    res = {}
    cols = ["accuracy", "balanced_accuracy", "auc"] + (["candidates_used"] if table == "results.csv" else []) + ["reached"]
    for c in cols:
        x = np.array([float(A[k][c]) if A[k][c] not in ("", "nan") else np.nan for k in A])
        y = np.array([float(B[k][c]) if B[k][c] not in ("", "nan") else np.nan for k in A])
        d = np.abs(x - y)
        d = np.where(np.isnan(x) & np.isnan(y), 0, d)
        res[c] = dict(entries=len(x), changed=int((d > 0).sum()), changed_beyond_1e_6=int((d > 1e-6).sum()), max_abs=float(np.nanmax(d)),
                      mean_abs_of_changed=float(d[d > 0].mean()) if (d > 0).any() else 0.0)
        if c == "accuracy":
            ch = [dict(zip(keys, k), old=A[k][c], new=B[k][c]) for k, dd in zip(A, d) if dd > 1e-6]
            res[c]["largest"] = sorted(ch, key=lambda r: -abs(float(r["old"]) - float(r["new"])))[:5]
            res[c]["cells_with_changes"] = sorted({(r["rule"], r["tau"], r["n_bootstrap"]) for r in ch})
    out[table] = res
print(json.dumps(out, indent=1, default=str))
