"""Run by tests/test_shard.py in a child process with XLA_FLAGS=--xla_force_host_platform_device_count=4.

argv: DATASET.npz SWEEP.toml OUT_DIR CACHE_DIR. Runs the CLI sweep on all (4) devices into OUT_DIR, then
compares, on one device and on all of them: the grid on the dataset, and a small dataset build (the
stand-in labeller of tests/test_dataset.py). Prints one JSON line."""
import json
import math
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from curiojax import cli  # noqa: E402
from curiojax.data import build as D  # noqa: E402
from curiojax.data.config import DataConfig  # noqa: E402
from curiojax.data.file import load_learn_npz  # noqa: E402
from curiojax.learning.grid import run_grid  # noqa: E402
from curiojax.learning.grid_config import Cell, GridConfig  # noqa: E402
from test_dataset import TINY, fake_labeller  # noqa: E402


def main() -> int:
    npz, toml, out, cache = sys.argv[1:5]
    devices = jax.devices()
    assert cli.main(["sweep", toml, "--dataset", npz, "--out", out]) == 0
    data = load_learn_npz(npz)
    cfg = GridConfig(cells=(Cell("curious", 10, 0.5), Cell("lasvm", 20, math.inf)), orderings=5,
                     n_select=20, checkpoints=(30, 60), curve_every=30, orderings_per_chunk=2)
    one = run_grid(data, cfg, jax.random.key(1), devices=devices[:1])
    many = run_grid(data, cfg, jax.random.key(1))
    grid_equal = all(np.array_equal(np.asarray(a), np.asarray(b))
                     for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(many)))
    # batch 6 over 4 devices: padded to 8 in the step
    cfg_data = DataConfig(**{**TINY.__dict__, "batch": 6})
    paths = [D.build_dataset(cfg_data, Path(cache) / name, progress=False, labeller=fake_labeller, devices=d)
             for name, d in (("one", devices[:1]), ("many", devices))]
    with np.load(paths[0]) as f, np.load(paths[1]) as g:
        dataset_equal = sorted(f.files) == sorted(g.files) and all(f[k].tobytes() == g[k].tobytes() for k in f.files)
    print(json.dumps({"devices": len(devices), "grid_equal": bool(grid_equal), "dataset_equal": bool(dataset_equal)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
