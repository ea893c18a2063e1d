"""`curiojax run`, `data`, `sweep` and `report`: a sweep file's data, grid and report."""
from __future__ import annotations

from curiojax.experiment import config, report, sweep
from curiojax.experiment.prepare import build_data, sweep_data, user_data
from curiojax.infra.io import check_folder_destination


def _sweep_and_report(args, report_too: bool) -> int:
    cfg = config.load(args.config)
    out = args.out or f"results/{cfg.name}"
    check_folder_destination(out, "--out")
    dataset = getattr(args, "dataset", None)
    if not dataset:
        check_folder_destination(args.cache, "--cache")
    prepared = user_data(cfg, dataset, out) if dataset else sweep_data(cfg, out, args.cache)
    sweep.run_sweep(cfg, prepared.data, out, data_id=prepared.data_id, label_stats=prepared.label_stats,
                    timings=dict(data_s=prepared.seconds))
    if report_too:
        report.make_report(out)
    print(out)
    return 0


def run(args) -> int:
    """data -> sweep -> report into --out (default results/<config stem>)."""
    return _sweep_and_report(args, report_too=True)


def grid(args) -> int:
    """The [learn] grid only, on [data]'s dataset or --dataset."""
    return _sweep_and_report(args, report_too=False)


def data(args) -> int:
    """Build (or find in the cache) the dataset of [data]; prints its path."""
    cfg = config.load(args.config)
    check_folder_destination(args.cache, "--cache")
    print(build_data(cfg, args.cache))
    return 0


def make_report(args) -> int:
    """The figures and report.md of a results folder; prints each file written."""
    check_folder_destination(args.dir, "results folder")
    for path in report.make_report(args.dir, args.metric):
        print(path)
    return 0
