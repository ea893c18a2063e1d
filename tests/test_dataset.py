"""Datasets: configuration checks and hash, the npz format and its exact feature round trip, flagged poses
resampled, the cache, determinism, and one end-to-end build with the real MJX labeller and the same with
the C engine, checked against the physics and each other. A stand-in labeller (pure JAX, no MJX) keeps the other builds fast; all its
builds share one compiled step (same perception, physics and batch)."""
import dataclasses
import json
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax import physics as ph
from curiojax.data import build as D
from curiojax.data.config import DataConfig, ENGINES, config_hash
from curiojax.data.file import DatasetError, decode_features, load_dataset
from curiojax.data.stats import label_stats
from curiojax.data.step import _step_for, fit_batch, histogram_table
from curiojax.experiment.prepare import user_data
from curiojax.infra.errors import ConfigError
from curiojax.perception.featurize import n_features
from curiojax.world import scene as sc


def small_physics() -> ph.PhysicsConfig:
    """One object slot (a box) per episode: the cheapest MJX model to compile."""
    return ph.PhysicsConfig(slots=(1, 0, 0))


TINY = DataConfig(train_poses=6, test_poses=4, objects=10, room_size=2.0, batch=4, physics=small_physics())
A = len(TINY.physics.angles_deg)


class FakeOutcome(typing.NamedTuple):
    traversable: jax.Array
    flagged: jax.Array
    displacement: jax.Array
    contact: jax.Array
    first_kind: jax.Array
    first_travel: jax.Array


def fake_labeller(scene, pose):
    """Stand-in physics: action 3 is flagged when the robot stands at x > 0.25 m (or in any room over
    2.9 m, so that such a room flags everything); even actions are traversable iff y <= 0 (odd ones iff
    y > 0); a blocked action 'touches' the nearest object left within 0.6 m, after 0.05 m of travel when
    it is within 0.3 m, else after 0.5 m."""
    a = jnp.arange(A)
    flagged = (a == 3) & ((pose[0] > 0.25) | (scene.room_size > 2.9))
    trav = ((a % 2 == 0) ^ (pose[1] > 0)) & ~flagged
    d = jnp.where(scene.valid, jnp.linalg.norm(scene.xy - pose[:2], axis=-1), jnp.inf)
    near = jnp.argmin(d)
    kind = jnp.where(trav | (d[near] >= 0.6), -1, scene.kind[near]).astype(jnp.int32)
    travel = jnp.where(kind < 0, jnp.nan, jnp.where(d[near] < 0.3, 0.05, 0.5))
    return FakeOutcome(trav, flagged, jnp.where(trav, 0.6, 0.1), kind >= 0, kind, travel)


def fake_rule(poses):
    """(A, n) the labels fake_labeller gives unflagged poses (n, 3)."""
    a = np.arange(A)[:, None]
    return ((a % 2 == 0) ^ (poses[None, :, 1] > 0)).astype(np.int32)


@pytest.fixture(scope="module")
def fake_path(tmp_path_factory):
    return D.build_dataset(TINY, tmp_path_factory.mktemp("cache"), progress=False, labeller=fake_labeller)


def test_config_checks_and_hash():
    for field, value in (("train_poses", 1), ("test_poses", 0), ("objects", 0), ("room_size", 0.5),
                         ("batch", 0), ("seed", -1), ("objects", 2.5), ("train_poses", True)):
        with pytest.raises(ConfigError, match=f"^{field} must be"):
            DataConfig(**{field: value})
    with pytest.raises(ConfigError, match="^physics must be"):
        DataConfig(physics={"slots": [1, 0, 0]})
    cfg = DataConfig(objects=12, room_size=2)
    assert cfg.perception.scene.n_objects == 12 and cfg.perception.scene.room_size == 2.0
    assert config_hash(cfg) == config_hash(DataConfig(objects=12, room_size=2.0))
    assert len(config_hash(cfg)) == 16 and int(config_hash(cfg), 16) >= 0
    changed = [DataConfig(objects=12, room_size=2.0, seed=1), DataConfig(objects=13, room_size=2.0),
               DataConfig(objects=12, room_size=2.0, physics=small_physics()),
               DataConfig(objects=12, room_size=2.0, train_poses=2999)]
    assert len({config_hash(c) for c in changed} | {config_hash(cfg)}) == len(changed) + 1
    json.dumps(cfg.to_dict())  # JSON-ready
    # the batch is for memory and speed only: not in the hash, nor in the file's configuration
    assert config_hash(dataclasses.replace(cfg, batch=7)) == config_hash(cfg)
    assert "batch" not in cfg.identity() and cfg.batch is None


def test_file_format_and_resampling(fake_path):
    ds = load_dataset(fake_path)
    assert fake_path.name == f"{config_hash(TINY)}.npz" and ds.config_hash == config_hash(TINY)
    assert ds.config == TINY.identity() and ds.labeller.endswith("fake_labeller")
    f = np.load(fake_path, allow_pickle=False)
    grids = 30 * 30
    assert f["train_dist"].shape == (6, grids, 3) and f["train_dist"].dtype == np.float32
    assert f["train_hist"].shape == (6, grids, 36) and f["train_hist"].dtype == np.uint8
    # each of the two histograms (phi: 18 bins, theta: 18 bins) counts a grid's 144 pixels at most once
    assert f["train_hist"][..., :18].sum(-1).max() <= 144 and f["train_hist"][..., 18:].sum(-1).max() <= 144
    assert f["train_hist"][..., :18].sum(-1).max() >= 100  # most pixels of some grid have a normal
    assert f["train_y"].dtype == np.uint8 and f["train_first_kind"].dtype == np.int8
    assert f["train_first_travel"].dtype == np.float32
    assert ds.X_train.shape == (6, n_features()) == (6, 35100) and ds.X_test.shape == (4, 35100)
    assert ds.X_train.dtype == np.float32 and ds.y_train.dtype == np.int32 and ds.y_test.shape == (A, 4)
    # Labels are the labeller's, pose by pose; the robot stands in the room with objects cleared under it.
    for info, y in ((ds.train, ds.y_train), (ds.test, ds.y_test)):
        assert np.array_equal(y, fake_rule(info.poses))
        assert info.present.shape == (len(info.poses), 10) and not np.any(info.present & ~info.scene.valid)
        here = lambda p: sc.Scene(**{**info.scene.__dict__, "valid": info.present[p]})
        assert all(bool(sc.footprint_clear(here(p), info.poses[p])) for p in range(len(info.poses)))
    # Resampling: a pose is rejected iff its action 3 was flagged (x > 0.25 m); the kept ones are the first
    # unflagged draws, and kept + rejected are exactly the draws examined.
    for info, need in ((ds.train, 6), (ds.test, 4)):
        assert np.all(info.poses[:, 0] <= 0.25) and np.all(info.flagged_poses[:, 0] > 0.25)
        assert np.array_equal(info.flagged_actions, np.tile(np.arange(A) == 3, (info.resampled, 1)))
        assert sorted(info.draw_index.tolist() + info.flagged_index.tolist()) == list(range(info.draws))
        assert info.draws == need + info.resampled and info.draw_index[-1] == info.draws - 1
    assert ds.train.resampled + ds.test.resampled >= 1  # the tiny rooms do reject poses (x > 0.25 is common)
    # The two rooms are different draws of the same statistics.
    assert not np.allclose(ds.train.scene.xy, ds.test.scene.xy)
    assert ds.train.scene.kind.shape == ds.test.scene.kind.shape and float(ds.test.scene.room_size) == 2.0
    stats = label_stats(ds)
    json.dumps(stats)
    assert stats["flagged"]["train"] == {"draws": ds.train.draws, "resampled_poses": ds.train.resampled,
                                         "flagged_episodes": ds.train.resampled,
                                         "flagged_episode_rate": round(ds.train.resampled / (ds.train.draws * A), 6)}
    y_all = np.concatenate([ds.y_train, ds.y_test], 1)
    assert stats["traversable_rate"] == [round(float(r.mean()), 6) for r in y_all]
    kinds = stats["per_kind"]["kinds"]
    assert sum(k["episodes"] for k in kinds.values()) == y_all.size
    assert kinds["none"]["traversable"] == int(y_all.sum())  # the stand-in touches only when blocked
    assert set(kinds) == {"box", "sphere", "upright cylinder", "lying cylinder", "none"}
    learn = ds.learn_data()
    assert learn.X_train.shape == (6, 35100) and learn.y_test.shape == (A, 4)


def test_features_round_trip_exactly(fake_path):
    """The stored rows decode to the very float32 features of the step (bit for bit); the stored poses
    are those of the documented keys."""
    ds = load_dataset(fake_path)
    step = _step_for(TINY, TINY.batch, fake_labeller)
    table = histogram_table(TINY.perception)
    _, pose_keys = D._keys(TINY.seed)
    scene = jax.tree.map(jnp.asarray, ds.train.scene)
    out = jax.device_get(step(scene, pose_keys["train"], jnp.int32(0), table))
    feats = out["feats"]
    assert out["exact"].all()
    for row, draw in enumerate(ds.train.draw_index):
        if draw < TINY.batch:
            assert np.array_equal(ds.X_train[row].view(np.uint32), feats[draw].view(np.uint32)), row
    n = feats.shape[0]
    hist = feats.reshape(n, 900, 39)[..., 3:]
    assert np.any((hist > 0) & (hist < 1))  # real fractions, not only 0 and 1
    counts = np.rint(hist * 144).astype(np.uint8)
    back = decode_features(feats.reshape(n, 900, 39)[..., :3], counts, table)
    assert np.array_equal(back.view(np.uint32), feats.view(np.uint32))
    # Draw i of a split is placed with fold_in(the split's pose key, i), as `perceive` does it.
    for row in (0, len(ds.train.poses) - 1):
        key = jax.random.fold_in(pose_keys["train"], int(ds.train.draw_index[row]))
        pose, here = jax.jit(sc.place_robot)(jax.random.split(key)[0], scene)
        np.testing.assert_allclose(np.asarray(pose), ds.train.poses[row], atol=1e-6)
        assert np.array_equal(np.asarray(here.valid), ds.train.present[row])


def test_cache_is_reused_and_builds_are_deterministic(fake_path, tmp_path, monkeypatch):
    mtime = fake_path.stat().st_mtime_ns
    with monkeypatch.context() as m:
        m.setattr(D, "_draw_split", lambda *a, **k: pytest.fail("recomputed a cached dataset"))
        assert D.build_dataset(TINY, fake_path.parent, progress=False, labeller=fake_labeller) == fake_path
    assert fake_path.stat().st_mtime_ns == mtime
    # built again at another batch (3 poses a step, not 4: other batch edges, other resampling turns)
    again = D.build_dataset(dataclasses.replace(TINY, batch=3), tmp_path, progress=False, labeller=fake_labeller)
    assert again.name == fake_path.name
    a, b = np.load(fake_path, allow_pickle=False), np.load(again, allow_pickle=False)
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:  # byte for byte (NaN included)
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
    other = D.build_dataset(dataclasses.replace(TINY, seed=1), fake_path.parent, progress=False,
                            labeller=fake_labeller)
    assert other != fake_path and other.exists()
    assert not np.array_equal(load_dataset(other).train.poses, load_dataset(fake_path).train.poses)
    # A file of the same configuration but another labeller (or hash) is not taken for a cache hit.
    tag = D._labeller_tag(fake_labeller)
    assert D._cached(again, config_hash(TINY), tag) and not D._cached(again, config_hash(TINY), "mjx")
    assert not D._cached(again, config_hash(dataclasses.replace(TINY, seed=1)), tag)


def test_a_batch_that_does_not_fit_is_lowered_with_one_line(fake_path, capsys):
    ds = load_dataset(fake_path)
    scene, table = jax.tree.map(jnp.asarray, ds.train.scene), histogram_table(TINY.perception)
    b, step = fit_batch(TINY, scene, table, fake_labeller, budget=2**50)
    assert b == TINY.batch and capsys.readouterr().err == ""
    need = step.memory_analysis().temp_size_in_bytes
    assert need > 0
    b, step = fit_batch(TINY, scene, table, fake_labeller, budget=need // 2)  # the buffers grow with the batch
    assert 1 <= b < TINY.batch
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"data: batch {TINY.batch} needs ") and f"using batch {b}" in err[0]
    assert step(scene, D._keys(0)[1]["train"], jnp.int32(0), table)["poses"].shape == (b, 3)


def test_too_many_flagged_fails_cleanly(tmp_path, capsys):
    cfg = dataclasses.replace(TINY, room_size=3.0)  # the stand-in flags every pose of a 3 m room
    with pytest.raises(DatasetError, match=r"train: only 0 of 6 poses .* in 12 draws \(12 had a flagged"):
        D.build_dataset(cfg, tmp_path, progress=True, labeller=fake_labeller)
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    err = capsys.readouterr().err
    assert "data: train: 0/6 poses (0%), batch 3, 12 rejected (flagged)" in err


def test_plain_user_file_and_bad_files(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "mine.npz"
    np.savez(path, X_train=rng.normal(size=(5, 4)), y_train=np.array([0, 1, 1, 0, 1]),
             X_test=rng.normal(size=(3, 4)), y_test=np.array([1, 0, 1]))
    ds = load_dataset(path)
    assert ds.y_train.shape == (1, 5) and ds.X_train.dtype == np.float32 and ds.train is None
    stats = label_stats(ds)
    assert stats["per_kind"] == {"available": False} and stats["flagged"] is None
    assert stats["traversable_rate"] == [0.625]
    np.savez(tmp_path / "half.npz", X_train=np.zeros((5, 4)))
    with pytest.raises(DatasetError, match="has no array y_train .needs X_train, y_train, X_test, y_test; it has X_train"):
        load_dataset(tmp_path / "half.npz")
    with pytest.raises(DatasetError, match="absent.npz: no such file"):
        load_dataset(tmp_path / "absent.npz")


def test_stats_without_first_kind(fake_path):
    ds = load_dataset(fake_path)
    ds = dataclasses.replace(ds, train=dataclasses.replace(ds.train, first_kind=None))
    assert label_stats(ds)["per_kind"] == {"available": False}


def test_real_physics_end_to_end_mjx_and_c_engines(tmp_path, capsys):
    """Scans and MJX labels in one jitted step, and the same poses labelled by C mj_step on the host (the
    CPU engine): same poses and features, labels that follow the physics' own rule and agree."""
    cfg = DataConfig(train_poses=3, test_poses=2, objects=10, room_size=3.0, batch=3, physics=small_physics(),
                       engine="mjx")
    path = D.build_dataset(cfg, tmp_path, progress=True)
    assert "data: train: 3/3 poses (100%), batch 1, 0 rejected (flagged)" in capsys.readouterr().err
    ds = load_dataset(path)
    assert ds.labeller == "mjx" and ds.X_train.shape == (3, 35100) and ds.y_train.shape == (A, 3)
    c_path = D.build_dataset(dataclasses.replace(cfg, engine="c"), tmp_path, progress=False)
    assert c_path != path
    dc = load_dataset(c_path)
    assert dc.labeller == "c"
    phys = cfg.physics
    agree = total = 0
    for d in (ds, dc):
        for info, y in ((d.train, d.y_train), (d.test, d.y_test)):
            # traversable <=> displacement >= success_fraction * expected (kept poses have no flagged action)
            assert np.array_equal(y, (info.displacement >= phys.success_fraction * phys.expected).astype(np.int32))
            assert np.all(info.displacement < phys.expected + 0.05)  # never beyond the free drive
            assert np.all(info.contact == (info.first_kind >= 0)) and np.all(np.isin(info.first_kind, (-1, 0)))
    # No pose was flagged by either engine here, so both kept the same draws: the scans are identical.
    assert np.array_equal(ds.train.draw_index, dc.train.draw_index) and np.array_equal(ds.X_train, dc.X_train)
    agree = int((ds.y_train == dc.y_train).sum() + (ds.y_test == dc.y_test).sum())
    total = ds.y_train.size + ds.y_test.size
    assert agree >= 0.9 * total, (agree, total)  # 35 of 35 when written (boxes only: no oblique cylinders)
    assert 0 < ds.y_train.sum() + ds.y_test.sum() < total  # both labels occur: the agreement is not trivial
    if ph.warp_installed():  # MuJoCo Warp: its own model (physics.engine in the hash), same rule
        w_cfg = dataclasses.replace(cfg, engine="warp")
        assert w_cfg.physics.engine == "warp"
        dw = load_dataset(D.build_dataset(w_cfg, tmp_path, progress=False))
        assert dw.labeller == "warp" and np.array_equal(dw.X_train, ds.X_train)
        agree_w = int((dw.y_train == ds.y_train).sum() + (dw.y_test == ds.y_test).sum())
        assert agree_w >= 0.9 * total, (agree_w, total)
    stats = label_stats(ds)
    json.dumps(stats)
    assert stats["flagged"]["total"]["draws"] >= 5 and stats["per_kind"]["available"]


def test_engine_is_checked_and_resolved():
    assert DataConfig(train_poses=2, test_poses=1).engine == "c"
    with pytest.raises(ConfigError, match="engine must be one of auto, mjx, warp, c"):
        DataConfig(engine="gpu")
    from curiojax.experiment import config
    assert config.ENGINES == ENGINES


def test_a_built_dataset_file_is_a_sweep_dataset_too(fake_path, tmp_path):
    """`curiojax sweep --dataset` takes a `curiojax data` file as well as a plain X/y npz: the same arrays
    as `load_dataset` decodes, keyed by the file's bytes."""
    from curiojax.experiment import config
    cfg = config.parse("[learn]\norderings = 1\ncheckpoints = [5]\nn_select = 10\nneighbours = 2\n"
                       "[[learn.grid]]\ntau = [0.5]\nn_bootstrap = [3]\n")
    prep = user_data(cfg, fake_path, tmp_path / "out")
    ds = load_dataset(fake_path)
    assert np.array_equal(np.asarray(prep.data.X_train), ds.X_train) and np.array_equal(np.asarray(prep.data.y_test), ds.y_test)
    assert prep.data_id.startswith("file:") and prep.label_stats is None


def test_c_engine_episodes_do_not_depend_on_the_batch():
    """The C engine's episodes are set up in the jitted step (for the host to step): a pose's episodes,
    float for float, must not depend on how many poses its batch holds (XLA's vectorised float code
    rounds by shape; before the fix 17% of the paper world's displacements moved when the batch did)."""
    cfg = DataConfig(train_poses=16, test_poses=4, objects=30, room_size=3.0, engine="c")   # no physics runs
    rooms, poses = D._keys(cfg.seed)
    scene = D._draw_room(rooms["train"], cfg.perception.scene)
    table = histogram_table(cfg.perception)
    whole = _step_for(cfg, 16, None)(scene, poses["train"], jnp.int32(0), table)["episodes"]
    step = _step_for(cfg, 5, None)
    parts = [step(scene, poses["train"], jnp.int32(s), table)["episodes"] for s in range(0, 16, 5)]
    for a, *b in zip(jax.tree.leaves(whole), *map(jax.tree.leaves, parts)):
        assert np.asarray(a).tobytes() == np.concatenate(b)[:16].tobytes()
