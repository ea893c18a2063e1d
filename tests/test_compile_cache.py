"""The compilation cache: a second process running the same sweep compiles nothing it compiled before,
with byte-identical tables; the folder's rules (flag, environment, default, none) and its bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from curiojax.infra import compile_cache

SWEEP = """\
[learn]
orderings = 2
checkpoints = [20, 40]
features = 10
neighbours = 5

[[learn.grid]]
tau = [0.5]
n_bootstrap = [10]
"""


def _cli(*argv, env=None):
    return subprocess.run([sys.executable, "-m", "curiojax.cli", *map(str, argv)], capture_output=True, text=True,
                          env=dict(os.environ, **(env or {})), timeout=600)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("in")
    rng = np.random.default_rng(0)
    X = rng.normal(size=(140, 30)).astype(np.float32)
    y = (X[:, :3].sum(1) > 0).astype(np.int32)
    np.savez(d / "mine.npz", X_train=X[:100], y_train=y[:100], X_test=X[100:], y_test=y[100:])
    (d / "small.toml").write_text(SWEEP)
    return d


def test_second_run_compiles_nothing(inputs, tmp_path):
    cache = tmp_path / "cache"
    runs = []
    for name in ("first", "second"):
        r = _cli("--compile-cache", cache, "sweep", inputs / "small.toml", "--dataset", inputs / "mine.npz",
                 "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads((tmp_path / name / "meta.json").read_text())["timings"]["compilation"])
    first, second = runs
    assert first["folder"] == second["folder"] == str(cache)
    assert first["misses"] > 0 and first["hits"] == 0
    assert second["misses"] == 0 and second["hits"] == first["misses"] and second["requests"] == first["requests"]
    assert second["compile_s"] < first["compile_s"] / 2
    assert any((cache / "jax").iterdir())
    for table in ("results.csv", "curves.csv"):
        assert (tmp_path / "first" / table).read_bytes() == (tmp_path / "second" / table).read_bytes()


def test_none_keeps_nothing(inputs, tmp_path):
    r = _cli("sweep", inputs / "small.toml", "--dataset", inputs / "mine.npz", "--out", tmp_path / "out",
             env={compile_cache.ENV: "none", "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert r.returncode == 0, r.stderr
    stats = json.loads((tmp_path / "out" / "meta.json").read_text())["timings"]["compilation"]
    assert stats["folder"] is None and stats["hits"] == stats["misses"] == 0
    assert stats["uncached"] == stats["requests"] > 0 and stats["compile_s"] > 0
    assert not (tmp_path / "xdg").exists()


def test_folder_rules(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.resolve() == tmp_path / "xdg" / "curiojax"
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "env"))
    assert compile_cache.resolve() == tmp_path / "env"
    assert compile_cache.resolve(tmp_path / "flag") == tmp_path / "flag"
    assert compile_cache.resolve("None") is None
    monkeypatch.setenv(compile_cache.ENV, "none")
    assert compile_cache.resolve() is None


def test_an_unusable_default_folder_turns_caching_off(monkeypatch, tmp_path):
    """Nobody named a folder and the default lies under a file: no error, nothing cached."""
    (tmp_path / "afile").write_text("x")
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "afile"))
    assert compile_cache.enable() is None and compile_cache.stats().folder is None


@pytest.mark.parametrize("how", ["flag", "env"])
def test_a_file_as_the_folder_is_refused(tmp_path, how):
    f = tmp_path / "afile"
    f.write_text("x")
    argv = ["--compile-cache", f] if how == "flag" else []
    r = _cli(*argv, "scan", "--seed", "0", "--out", tmp_path / "s.png", env={compile_cache.ENV: str(f)})
    assert r.returncode == 2
    field = "--compile-cache" if how == "flag" else "$CURIOJAX_COMPILE_CACHE"
    assert r.stderr.strip().count("\n") == 0 and field in r.stderr and "is a file" in r.stderr
    assert not (tmp_path / "s.png").exists()
