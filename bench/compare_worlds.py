"""Draws worlds' learnability ladders side by side, from audit.json files (or the first point of a
bench/calibrate_worlds.py JSON), one figure per metric.

    python bench/compare_worlds.py NAME=FILE [NAME=FILE ...] --out DIR
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("worlds", nargs="+", help="NAME=audit.json (or a calibration JSON: its first point)")
    p.add_argument("--out", default="results/worlds")
    args = p.parse_args()
    from curiojax.experiment import plots
    from curiojax.infra.io import save_figure
    audits = {}
    for item in args.worlds:
        name, path = item.split("=", 1)
        d = json.loads(Path(path).read_text())
        audits[name] = d["points"][0]["audit"] if "points" in d else d
    for metric in ("accuracy", "balanced_accuracy", "auc"):
        path = Path(args.out) / f"worlds-{metric}.png"
        save_figure(plots.worlds_figure(audits, metric), path)
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
