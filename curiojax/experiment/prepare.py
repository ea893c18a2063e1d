"""The data of a sweep: [data]'s dataset, built by `curiojax.data.build` or found in the cache, or a
user's npz; either checked against [learn] and the results folder before any work.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from curiojax.data import file as datafile
from curiojax.data.file import LearnData
from curiojax.experiment import config as cf
from curiojax.experiment.sweep import check_out_dir, file_fingerprint
from curiojax.infra.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Prepared:
    """Data ready for `run_sweep`: the arrays, their identity (for the parts' hash), the dataset's label
    statistics (None for a user's file) and the seconds it took to get them."""

    data: LearnData
    data_id: str
    label_stats: dict | None
    seconds: float


def data_config(cfg: cf.SweepConfig):
    """The DataConfig of [data]; its own validation errors are named under data."""
    from curiojax.data.config import DataConfig  # lazy: pulls in the physics (MuJoCo, MJX)
    try:
        return DataConfig(**cfg.data_kwargs)
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith("data.") else f"data.{msg}") from None


def build_data(cfg: cf.SweepConfig, cache_dir: str | Path = "results/cache") -> Path:
    """Build [data]'s dataset (or find it in the cache, by its configuration hash); its npz path."""
    from curiojax.data import build
    return build.build_dataset(data_config(cfg), cache_dir=cache_dir, progress=True)


def sweep_data(cfg: cf.SweepConfig, out_dir: str | Path, cache_dir: str | Path = "results/cache") -> Prepared:
    """The dataset of [data], built or loaded from the cache, after every check that needs no data
    (so that a bad file or a folder of another configuration fails before any data is drawn)."""
    from curiojax.data import build, config as data_cfg, stats
    dcfg = data_config(cfg)
    n_actions = len(dcfg.physics.angles_deg)
    cf.check_fits(cfg.learn, dcfg.train_poses, n_actions, "[data]")
    data_id = f"dataset:{data_cfg.config_hash(dcfg)}"
    check_out_dir(out_dir, cf.learn_hash(cfg, data_id))
    t0 = time.perf_counter()
    ds = datafile.load_dataset(build.build_dataset(dcfg, cache_dir=cache_dir, progress=True))
    data = ds.learn_data()
    return Prepared(data, data_id, stats.label_stats(ds), time.perf_counter() - t0)


def user_data(cfg: cf.SweepConfig, path: str | Path, out_dir: str | Path) -> Prepared:
    """A user's npz (`file.check_learn_arrays`) or a dataset file of `curiojax data` (any cache, any
    version of the code that shares its format: `file.load_dataset`); [data] is ignored."""
    t0 = time.perf_counter()
    arrays = datafile.read_npz(path, "dataset")
    if "format" in arrays:
        data = datafile.dataset_from_arrays(arrays, Path(path)).learn_data()
    else:
        data = datafile.check_learn_arrays(arrays, path)
    del arrays
    cf.check_fits(cfg.learn, int(data.X_train.shape[0]), int(data.y_train.shape[0]), str(path))
    data_id = f"file:{file_fingerprint(path)}"
    check_out_dir(out_dir, cf.learn_hash(cfg, data_id))
    return Prepared(data, data_id, None, time.perf_counter() - t0)
