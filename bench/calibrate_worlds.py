"""Calibrates the world knobs of [data] with the learnability audit: a grid of density x turning
clearance x per-kind mass, each point a small dataset (C engine) and its ladder, into one table.

    python bench/calibrate_worlds.py [--train 200] [--test 150] [--grid JSON] [--name search] [--out results/worlds]

--grid replaces the grid: a JSON object of [data] keys to lists of values. Writes OUT/NAME.json (every
point's audit summary) and OUT/NAME.md (one row per point: traversable
rate range over the actions, rates by first-touched kind (touched before the success distance where the
dataset records where: those contacts can decide a label), majority / linear / probe / oracle accuracy
averaged over the actions, and which of the learnable world's targets hold). Datasets are cached, so a
rerun only audits.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

from curiojax.data.config import DataConfig
from curiojax.data.file import load_dataset

GRID = dict(density=(30 / 9, 45 / 9), turn_clearance=(0.0, 0.3), rolling_mass=(None, 10.0))


def summary(result: dict) -> dict:
    acts = result["actions"]
    rate = [e["traversable_rate"]["train"] for e in acts]
    mean = lambda rung, k="accuracy": sum(e["rungs"][rung][k] for e in acts) / len(acts)
    def pooled(name, where=None):  # over the actions: the kind's traversable rate (where: "before", "after")
        parts = [e["per_kind"][name] if where is None else e["per_kind"][name].get(where) for e in acts]
        if any(p is None for p in parts):
            return None
        n = sum(p["episodes"] for p in parts)
        return sum(p["episodes"] * (p["rate"] or 0) for p in parts) / n if n else None
    names = ("box", "sphere", "upright cylinder", "lying cylinder")
    every = {name: pooled(name) for name in names}
    before = {name: pooled(name, "before") for name in names}
    # the targets read the contacts that could decide a label: those before the success distance
    kinds = before if all(v is not None for v in before.values()) else every
    margin = lambda rung: min(e["rungs"][rung]["accuracy"] - e["rungs"]["majority"]["accuracy"] for e in acts)
    return {"rate_min": min(rate), "rate_max": max(rate), "kinds": kinds, "kinds_every_touch": every,
            "majority": mean("majority"), "linear": mean("linear"), "probe": mean("probe"), "oracle": mean("oracle"),
            "linear_auc": mean("linear", "auc"), "linear_margin_min": margin("linear"), "probe_margin_min": margin("probe"),
            "targets": {"rates_30_70": 0.3 <= min(rate) and max(rate) <= 0.7,
                        "spheres_60": (kinds["sphere"] or 0) >= 0.6, "lying_40": (kinds["lying cylinder"] or 0) >= 0.4,
                        "blocking_20": max(kinds["box"] or 0, kinds["upright cylinder"] or 0) <= 0.2,
                        "linear_10": margin("linear") >= 0.10, "probe_15": margin("probe") >= 0.15}}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", type=int, default=200)
    p.add_argument("--test", type=int, default=150)
    p.add_argument("--out", default="results/worlds")
    p.add_argument("--cache", default="results/cache")
    p.add_argument("--only-data", action="store_true", help="build the datasets, audit nothing")
    p.add_argument("--grid", type=json.loads, default=GRID, help="JSON: [data] key -> list of values")
    p.add_argument("--name", default="search", help="stem of the two files written")
    args = p.parse_args()
    grid = args.grid
    import jax

    from curiojax import audit
    from curiojax.experiment import config
    from curiojax.data import build as D
    from curiojax.infra.io import device_info, write_text_atomic
    learn = config.LearnConfig()
    rows = []
    for values in itertools.product(*grid.values()):
        knobs = dict(zip(grid, values))
        cfg = DataConfig(train_poses=args.train, test_poses=args.test, room_size=3.0, batch=50, **knobs)
        t0 = time.perf_counter()
        path = D.build_dataset(cfg, args.cache, progress=False)
        t_data = time.perf_counter() - t0
        print(f"{knobs}: data {t_data:.0f} s", file=sys.stderr, flush=True)
        if args.only_data:
            continue
        acfg = audit.AuditConfig(repeat_poses=32)
        result = audit.run_audit(load_dataset(path), learn, cfg.physics, acfg, jax.random.key(0))
        rows.append({"knobs": knobs, "objects": cfg.objects, "dataset": str(path), "data_s": round(t_data, 1),
                     "audit_s": round(time.perf_counter() - t0 - t_data, 1), "summary": summary(result),
                     "audit": result})
        print(json.dumps({"knobs": knobs, **rows[-1]["summary"]}), file=sys.stderr, flush=True)
    if args.only_data:
        return 0
    out = Path(args.out)
    write_text_atomic(out / f"{args.name}.json", json.dumps({"device": device_info(), "train": args.train,
                                                       "test": args.test, "grid": {k: list(v) for k, v in grid.items()},
                                                       "points": rows}, indent=1) + "\n")
    pct = lambda v: "–" if v is None else f"{100 * v:.0f}"
    md = ["| knobs | objects | traversable (min–max over actions) | "
          "sphere / lying / upright / box | majority | linear | probe | oracle | targets met |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s, k = r["summary"], r["knobs"]
        kinds = " / ".join(pct(s["kinds"][n]) for n in ("sphere", "lying cylinder", "upright cylinder", "box"))
        met = [name for name, ok in s["targets"].items() if ok]
        shown = ", ".join(f"{n} {v:.3g}" if isinstance(v, float) else f"{n} {v}" for n, v in k.items())
        md.append(f"| {shown} | {r['objects']} | "
                  f"{pct(s['rate_min'])}–{pct(s['rate_max'])}% | {kinds} | {pct(s['majority'])} | {pct(s['linear'])} | "
                  f"{pct(s['probe'])} | {pct(s['oracle'])} | {len(met)}/6: {', '.join(met)} |")
    write_text_atomic(out / f"{args.name}.md", "\n".join(md) + "\n")
    print(out / f"{args.name}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
