"""The dataset file and the learning arrays, read safely: every array read inside one guarded block (a
truncated file or a bad CRC is a one-line error naming the file, not a traceback), no pickles, and a
user's learning arrays checked before any work.

`read_npz(path, what) -> {name: array}`; `check_learn_arrays(arrays, path) -> LearnData`: X_train (n, d)
and X_test (n_test, d) finite real numbers that fit float32, y_train (n,) or (A, n) and y_test (n_test,)
or (A, n_test) labels in {0, 1}, A >= 1, n >= 2, n_test >= 1, d >= 1. `load_dataset(path) -> Dataset`:
a file of `data.build.build_dataset` or a user's plain npz.

File format (`build_dataset` writes `<cache_dir>/<config_hash>.npz`; `numpy.load(path)` reads it without
pickles). A = actions, n = poses kept in the split, m = poses rejected there, N = object slots of a room,
G = grids (900), H = histogram bins per grid (36), P = pixels per grid (144):

=============================  ===========  ==========================================================
key                            shape        dtype, meaning (units)
=============================  ===========  ==========================================================
format                         ()           str "curiojax-dataset/1"
config_json, config_hash       ()           str: `dataclasses.asdict(DataConfig)` as JSON; `config_hash`
labeller                       ()           str: the engine, "mjx" (physics.make_labeller) or "c"
                                            (physics.RolloutEngine), or the injected function
versions_json, device          ()           str: package versions; the device that built it
actions_deg                    (A,)         float32 turn of each action (deg, counter-clockwise)
expected, success_fraction     ()           float32 free-drive displacement (m); label threshold (1)
hist_table                     (P + 1,)     float32: hist_table[k] is the feature value of a histogram
                                            entry holding k of the grid's P pixels (k / P as rounded
                                            by the device's featurize)
{s}_dist                       (n, G, 3)    float32 min, max, mean range of each grid (m)
{s}_hist                       (n, G, H)    uint8 pixel counts (k of P) of the normal histograms
                                            (uint16 when P > 255; float32 feature values, as is, in
                                            the unexpected case that a value was not k / P exactly)
{s}_y                          (A, n)       uint8 traversable (1) or not (0)
{s}_displacement               (A, n)       float32 robot travel along the intended heading (m)
{s}_contact                    (A, n)       bool the robot touched an object
{s}_first_kind                 (A, n)       int8 kind code of the first object touched, -1 none (absent
                                            when the labeller does not give it)
{s}_first_travel               (A, n)       float32 robot travel along the heading (m) at that first
                                            touch, NaN none (absent when the labeller does not give it)
{s}_poses                      (n, 3)       float32 x, y (m), yaw (rad)
{s}_present                    (n, N)       bool objects left in the room at that pose
{s}_draw_index                 (n,)         int32 draw i of each kept pose (key: see above)
{s}_uncertified_rays,          (n,)         int32 scanner diagnostics (`scanner.ScanInfo`)
{s}_inexact_rays
{s}_draws                      ()           int32 poses drawn up to the last kept one
{s}_flagged_poses              (m, 3)       float32 the rejected poses
{s}_flagged_actions            (m, A)       bool which of their actions were flagged
{s}_flagged_index              (m,)         int32 their draw indices
{s}_scene_kind                 (N,)         int8 the room as drawn (`scene.Scene`; kind codes there)
{s}_scene_size, _xy, _yaw      (N, 3), ...  float32 (m, m, rad)
{s}_scene_valid                (N,)         bool
{s}_scene_room_size,           ()           float32 (m)
{s}_scene_wall_height
=============================  ===========  ==========================================================

with {s} = train, test. Feature vector of a pose: concatenate(dist, hist_table[hist]) along the last axis,
flattened, which is `featurize`'s order (grid-major, 39 channels: 3 distances then the histograms); the
round trip is exact (checked for every pose when the file is written, and by tests/test_dataset.py).

`load_dataset` also reads a user's plain npz of `X_train` (n, d), `y_train` (n,) or (A, n) in {0, 1},
`X_test`, `y_test` (the format of `curiojax sweep --dataset`).
"""
from __future__ import annotations

import dataclasses
import json
import zipfile
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.infra.errors import ConfigError, check
from curiojax.world.scene import Scene

FORMAT = "curiojax-dataset/1"
SPLITS = ("train", "test")
LEARN_ARRAYS = ("X_train", "y_train", "X_test", "y_test")
_F32_MAX = float(np.finfo(np.float32).max)


class DatasetError(ConfigError):
    """A dataset cannot be built or read as configured; the message says why (one line)."""


def read_npz(path: str | Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of an npz file, read at once (what: how the message names the file, e.g. "dataset")."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path}: no such file")
    try:
        # opened here, so that it is closed even when numpy gives up half-way
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":   # numpy calls anything it does not know a pickle
                raise ConfigError(f"{what} {path} is not an npz file (an npz is a zip of .npy arrays)")
            fh.seek(0)
            z = np.load(fh, allow_pickle=False)
            if not hasattr(z, "files"):
                raise ConfigError(f"{what} {path} is a single .npy array, not an npz of named arrays")
            with z:
                return {k: z[k] for k in z.files}
    except ConfigError:
        raise
    except ValueError as e:
        msg = " ".join(str(e).split())
        if "pickle" in msg.lower():
            raise ConfigError(f"{what} {path} holds an array that is not plain numbers ({msg})") from None
        raise ConfigError(f"{what} {path} is not a readable npz file ({msg})") from None
    except (OSError, EOFError, RuntimeError, NotImplementedError, zipfile.BadZipFile, zlib.error) as e:
        # a truncated file, a bad CRC, a zip member cut short
        raise ConfigError(f"{what} {path} is damaged or not an npz file ({' '.join(str(e).split())})") from None


def _check(cond: bool, path, name: str, allowed: str, value) -> None:
    if not cond:
        raise ConfigError(f"{path}: {name} must be {allowed} (got {value})")


def check_learn_arrays(arrays: dict[str, np.ndarray], path: str | Path) -> LearnData:
    """The four learning arrays of a user's npz, checked (see the module docstring), as LearnData."""
    missing = [k for k in LEARN_ARRAYS if k not in arrays]
    if missing:
        raise ConfigError(f"{path} has no array {missing[0]} (needs {', '.join(LEARN_ARRAYS)}; it has "
                          f"{', '.join(arrays) or 'none'})")
    X, y, Xt, yt = (arrays[k] for k in LEARN_ARRAYS)
    for name, a in (("X_train", X), ("X_test", Xt)):
        _check(a.dtype.kind in "fiu", path, name, "real numbers", a.dtype)
    _check(X.ndim == 2 and X.shape[0] >= 2 and X.shape[1] >= 1, path, "X_train", "of shape (n >= 2, d >= 1)", X.shape)
    _check(Xt.ndim == 2 and Xt.shape[0] >= 1 and Xt.shape[1] == X.shape[1], path, "X_test",
           f"of shape (n_test >= 1, {X.shape[1]})", Xt.shape)
    _check(y.ndim in (1, 2) and y.shape[-1:] == (X.shape[0],) and (y.ndim == 1 or y.shape[0] >= 1), path, "y_train",
           f"of shape ({X.shape[0]},) or (A >= 1, {X.shape[0]})", y.shape)
    _check(yt.shape[-1:] == (Xt.shape[0],) and yt.shape[:-1] == y.shape[:-1], path, "y_test",
           f"of shape {y.shape[:-1] + (Xt.shape[0],)}", yt.shape)
    for name, a in (("y_train", y), ("y_test", yt)):
        ok = a.dtype.kind in "biuf" and bool(np.isin(a, (0, 1)).all())
        _check(ok, path, name, "labels in {0, 1}", np.unique(a)[:5].tolist() if a.dtype.kind in "biuf" else a.dtype)
    for name, a in (("X_train", X), ("X_test", Xt)):
        if a.dtype.kind == "f":
            _check(bool(np.isfinite(a).all()), path, name, "finite", "NaN or inf values")
        # checked before the cast to float32, which would overflow to inf with a numpy warning
        big = float(np.abs(a).max(initial=0))
        _check(big <= _F32_MAX, path, name, f"within float32's range (|x| <= {_F32_MAX:.3g})", f"|x| up to {big:.3g}")
    return LearnData.create(X, y.astype(np.int32), Xt, yt.astype(np.int32))


def load_learn_npz(path: str | Path) -> LearnData:
    """A user's dataset npz (the module docstring), read and checked; every problem is one line."""
    return check_learn_arrays(read_npz(path, "dataset"), path)


@dataclasses.dataclass(frozen=True)
class SplitInfo:
    """What a split of a built dataset holds besides features and labels (numpy; A actions, n kept
    poses, m rejected, N object slots).

    poses (n, 3) x, y (m), yaw (rad); present (n, N) bool; displacement (A, n) m; contact (A, n) bool;
    first_kind (A, n) int32 kind code of the first object touched, -1 none (None: not given by the
    labeller); first_travel (A, n) robot travel (m) at that first touch, NaN none (None: not given);
    draw_index (n,); uncertified_rays, inexact_rays (n,); draws: poses drawn up to the last
    kept one; flagged_poses (m, 3), flagged_actions (m, A) bool, flagged_index (m,): the rejected draws;
    scene: the room as drawn (`scene.Scene` of numpy arrays).
    """

    poses: np.ndarray
    present: np.ndarray
    displacement: np.ndarray
    contact: np.ndarray
    first_kind: np.ndarray | None
    first_travel: np.ndarray | None
    draw_index: np.ndarray
    uncertified_rays: np.ndarray
    inexact_rays: np.ndarray
    draws: int
    flagged_poses: np.ndarray
    flagged_actions: np.ndarray
    flagged_index: np.ndarray
    scene: Scene

    @property
    def resampled(self) -> int:
        """Poses rejected for a flagged action (and replaced by further draws)."""
        return int(len(self.flagged_index))

    @property
    def flagged_episodes(self) -> int:
        return int(self.flagged_actions.sum())


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Features and labels, numpy. X_train (n, d) float32; y_train (A, n) int32 in {0, 1} (1 =
    traversable); X_test (n_test, d); y_test (A, n_test). train/test: `SplitInfo` (None for a user's
    plain file); actions_deg (A,) or None; config: the DataConfig as a dict, config_hash, labeller (str),
    or None; path: the file read."""

    X_train: np.ndarray
    y_train: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    train: SplitInfo | None = None
    test: SplitInfo | None = None
    actions_deg: tuple[float, ...] | None = None
    config: dict | None = None
    config_hash: str | None = None
    labeller: str | None = None
    path: Path | None = None

    def learn_data(self) -> LearnData:
        """The checked `file.LearnData` of these arrays."""
        return LearnData.create(self.X_train, self.y_train, self.X_test, self.y_test)


def decode_features(dist: np.ndarray, hist: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(n, G*(3+H)) float32 feature rows from dist (n, G, 3) and hist (n, G, H) counts (or float32
    values), in `featurize`'s order."""
    values = hist if hist.dtype == np.float32 else table[hist]
    return np.concatenate([dist.astype(np.float32), values], axis=-1).reshape(len(dist), -1)


def _split(f: dict, s: str) -> SplitInfo:
    scene = Scene(kind=f[f"{s}_scene_kind"].astype(np.int32), size=f[f"{s}_scene_size"], xy=f[f"{s}_scene_xy"],
                  yaw=f[f"{s}_scene_yaw"], valid=f[f"{s}_scene_valid"], room_size=f[f"{s}_scene_room_size"],
                  wall_height=f[f"{s}_scene_wall_height"])
    kind = f[f"{s}_first_kind"].astype(np.int32) if f"{s}_first_kind" in f else None
    travel = f[f"{s}_first_travel"] if f"{s}_first_travel" in f else None
    return SplitInfo(poses=f[f"{s}_poses"], present=f[f"{s}_present"], displacement=f[f"{s}_displacement"],
                     contact=f[f"{s}_contact"], first_kind=kind, first_travel=travel, draw_index=f[f"{s}_draw_index"],
                     uncertified_rays=f[f"{s}_uncertified_rays"], inexact_rays=f[f"{s}_inexact_rays"],
                     draws=int(f[f"{s}_draws"]), flagged_poses=f[f"{s}_flagged_poses"],
                     flagged_actions=f[f"{s}_flagged_actions"], flagged_index=f[f"{s}_flagged_index"], scene=scene)


def load_dataset(path: str | Path) -> Dataset:
    """Reads a file of `build_dataset` (module docstring) or a user's plain npz of X_train, y_train,
    X_test, y_test (checked by `file.check_learn_arrays`). Raises DatasetError (one line) for a
    missing, damaged or unreadable file or missing arrays."""
    try:
        arrays = read_npz(Path(path), "dataset")
    except ConfigError as e:
        raise DatasetError(str(e)) from None
    return dataset_from_arrays(arrays, Path(path))


def dataset_from_arrays(f: dict[str, np.ndarray], path: Path) -> Dataset:
    """`load_dataset` of a file's arrays already read (`file.read_npz`)."""
    try:
        if "format" not in f:
            data = check_learn_arrays(f, path)
            return Dataset(X_train=np.asarray(data.X_train), y_train=np.asarray(data.y_train),
                           X_test=np.asarray(data.X_test), y_test=np.asarray(data.y_test), path=path)
        fmt = str(f["format"])
        check(fmt == FORMAT, "dataset format", f"{FORMAT!r} (rebuild the dataset)", fmt)
        table = f["hist_table"]
        X = {s: decode_features(f[f"{s}_dist"], f[f"{s}_hist"], table) for s in SPLITS}
        y = {s: f[f"{s}_y"].astype(np.int32) for s in SPLITS}
        return Dataset(X_train=X["train"], y_train=y["train"], X_test=X["test"], y_test=y["test"],
                       train=_split(f, "train"), test=_split(f, "test"),
                       actions_deg=tuple(float(a) for a in f["actions_deg"]),
                       config=json.loads(str(f["config_json"])), config_hash=str(f["config_hash"]),
                       labeller=str(f["labeller"]), path=path)
    except KeyError as e:
        raise DatasetError(f"dataset {path} has no array {e} (damaged or of another version; rebuild it)") from None
    except ConfigError as e:
        raise DatasetError(str(e)) from None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LearnData:
    """A labelled pool and test set; actions share the features and differ in labels.

    X_train: (n, d) float32 candidate features. y_train: (A, n) int32 labels in {0, 1} (1 = traversable).
    X_test: (n_test, d) float32. y_test: (A, n_test) int32.
    """

    X_train: jax.Array
    y_train: jax.Array
    X_test: jax.Array
    y_test: jax.Array

    @classmethod
    def create(cls, X_train, y_train, X_test, y_test) -> "LearnData":
        """Checked construction; y of shape (n,) is taken as one action."""
        X_train, X_test = np.asarray(X_train, np.float32), np.asarray(X_test, np.float32)
        y_train, y_test = np.atleast_2d(np.asarray(y_train)), np.atleast_2d(np.asarray(y_test))
        check(X_train.ndim == 2 and X_train.shape[0] >= 2, "X_train", "a 2-D array (n >= 2, d)", X_train.shape)
        check(X_test.ndim == 2 and X_test.shape[1] == X_train.shape[1], "X_test",
               f"a 2-D array (n_test, {X_train.shape[1]})", X_test.shape)
        check(bool(np.isfinite(X_train).all() and np.isfinite(X_test).all()), "X_train/X_test",
               "finite", "non-finite values")
        check(y_train.shape[1:] == (X_train.shape[0],), "y_train", f"of shape (A, {X_train.shape[0]})", y_train.shape)
        check(y_test.shape == (y_train.shape[0], X_test.shape[0]), "y_test",
               f"of shape ({y_train.shape[0]}, {X_test.shape[0]})", y_test.shape)
        for name, y in (("y_train", y_train), ("y_test", y_test)):
            check(bool(np.isin(y, (0, 1)).all()), name, "labels in {0, 1}", np.unique(y)[:5].tolist())
        return cls(jnp.asarray(X_train), jnp.asarray(y_train, jnp.int32), jnp.asarray(X_test),
                   jnp.asarray(y_test, jnp.int32))
