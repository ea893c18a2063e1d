"""`curiojax audit CONFIG`: the learnability ladder of a sweep file's dataset (or --dataset): audit.json,
audit.md and ladder-action<a>.png under --out (default results/audit-<config stem>)."""
from __future__ import annotations

import dataclasses
import json

import jax

from curiojax import audit
from curiojax.data import build as D
from curiojax.data.file import load_dataset
from curiojax.experiment import config, plots
from curiojax.experiment.prepare import data_config
from curiojax.infra.io import check_folder_destination, device_info, save_figure, write_text_atomic


def main(args) -> int:
    cfg = config.load(args.config)
    out = check_folder_destination(args.out or f"results/audit-{cfg.name}", "--out")
    dcfg = data_config(cfg)
    ds = load_dataset(args.dataset) if args.dataset else load_dataset(D.build_dataset(dcfg, args.cache))
    acfg = audit.AuditConfig(repeat_poses=args.repeat_poses, probe=dataclasses.replace(
        audit.ProbeConfig(), steps=args.probe_steps))
    physics = dcfg.physics if ds.test is not None else None
    result = audit.run_audit(ds, cfg.learn, physics, acfg, jax.random.key(cfg.learn.seed))
    result.update(dataset=str(ds.path), config=str(args.config), device=device_info())
    write_text_atomic(out / "audit.json", json.dumps(result, indent=1) + "\n")
    write_text_atomic(out / "audit.md", audit.audit_md(result, cfg.name))
    for e in result["actions"]:
        angle = "" if e["angle_deg"] is None else f" ({e['angle_deg']:+g}°)"
        save_figure(plots.ladder_figure(e, f"{cfg.name}, action {e['action']}{angle}"),
                    out / f"ladder-action{e['action']}.png")
    print(out)
    return 0
