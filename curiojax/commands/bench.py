"""`curiojax bench NAME`: one benchmark of `curiojax.benchmarks`, its JSON under --out-dir."""
from __future__ import annotations

import importlib

from curiojax.infra.io import check_folder_destination

NAMES = ("scan", "learn", "physics", "scale", "online")


def main(args) -> int:
    check_folder_destination(args.out_dir, "--out-dir")
    module = importlib.import_module(f"curiojax.benchmarks.{args.name}")
    kwargs = dict(out_dir=args.out_dir, quick=args.quick, tag=args.tag)
    if args.name == "physics":
        kwargs.update(batches=args.batches, engines=args.engine, baseline=args.baseline)
    if args.name == "online":
        kwargs.update(dataset=args.dataset, public=args.public, orderings=args.orderings,
                      n_bootstrap=args.n_bootstrap, checkpoints=args.checkpoints, scaling=args.scaling,
                      bias=args.bias)
    if args.name == "learn" and args.pool:
        from curiojax.benchmarks import learn_pool
        return learn_pool.run(args.pool, args.out_dir, args.tag, max_gb=args.max_gb,
                              baseline=args.baseline or learn_pool.BASELINE, n_features=args.features,
                              n_select=args.n_select, n_test=args.n_test, actions=args.actions,
                              orderings=args.orderings, cold_only=args.cold_only)
    return module.run(**kwargs)
