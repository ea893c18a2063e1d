"""One markdown table of the paper's claims across results folders (their findings.json, written by
`curiojax report`): per claim, comparison and metric, the pooled median difference (points) with its 95%
interval, the Wilcoxon p, the orderings and the verdict.

    python bench/findings_table.py NAME=DIR [NAME=DIR ...] [--metrics accuracy,balanced_accuracy,auc]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from curiojax.experiment.report import METRIC_NAMES as NAMES


def cell(c) -> str:
    if c == "ceiling":
        return "ceiling"
    tau = "none" if c["tau"] == "inf" else f"{c['tau']:g}"
    return f"n_b {c['n_bootstrap']}, τ {tau}" if c["rule"] == "curious" else f"{c['rule']} n_b {c['n_bootstrap']}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="NAME=DIR, a results folder with findings.json")
    p.add_argument("--metrics", default="accuracy,balanced_accuracy,auc")
    args = p.parse_args()
    metrics = args.metrics.split(",")
    rows = ["| world | claim | comparison | at | " + " | ".join(NAMES[m] for m in metrics) + " |",
            "|---|---|---|---|" + "---|" * len(metrics)]
    for item in args.folders:
        name, folder = item.split("=", 1)
        f = json.loads((Path(folder) / "findings.json").read_text())
        first = f["metrics"][metrics[0]] if metrics[0] in f["metrics"] else f["metrics"]["accuracy"]
        for i, claim in enumerate(first):
            for j, comp in enumerate(claim["comparisons"]):
                out = []
                for m in metrics:
                    r = f["metrics"][m][i]["comparisons"][j]["pooled"] if m in f["metrics"] else None
                    if r is None or r["median"] is None:
                        out.append("–")
                        continue
                    lo, hi = r["ci95"]
                    verdict = r["verdict"] + (" (at chance)" if r.get("at_chance") else "")
                    out.append(f"{100 * r['median']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}], p {r['p']:.2g}, "
                               f"n {r['orderings']}: **{verdict}**")
                rows.append(f"| {name} | {claim['claim']} | {cell(comp['a'])} − {cell(comp['b'])} | "
                            f"{comp['checkpoint']} | " + " | ".join(out) + " |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
