"""`curiojax bench learn --quick` end to end through the command layer: the JSON it writes names the
device and measures both the grid and its scikit-learn baseline on the same data."""
import json
import subprocess
from pathlib import Path

from curiojax import cli


def test_bench_learn_quick_writes_its_json(tmp_path):
    assert cli.main(["bench", "learn", "--quick", "--out-dir", str(tmp_path), "--tag", "t"]) == 0
    out = json.loads((tmp_path / "learn-t.json").read_text())
    assert out["benchmark"] == "learn" and out["quick"] is True
    assert {"platform", "device_kind", "device_count", "host_cpus"} <= set(out["device"])
    assert out["jax"]["candidates_per_s"] > 0 and out["sklearn_loop"]["measured"]
    assert out["sizes"]["orderings"] == 2 and out["speedup_vs_sklearn_loop"] > 0


def test_bench_physics_c_times_old_and_new_engines_on_the_same_episodes(tmp_path):
    """`bench physics --engine c`: both worlds, today's XML pool, the rollout engine and the bare loop on
    the same episodes; the rollout engine's labels equal the same model's per-episode XML labels."""
    from curiojax.benchmarks import c_engine
    assert c_engine.run(str(tmp_path), quick=True, tag="t", episodes=14) == 0
    out = json.loads((tmp_path / "physics-c-t.json").read_text())
    assert set(out["worlds"]) == {"paper", "learnable"} and out["episodes"] == 14
    for row in out["worlds"].values():
        for k in ("today_xml_pool", "rollout_1_thread", "bare_mj_step_1_thread"):
            assert row[k]["env_steps_per_s"] > 0
        same = row["agreement"]["with_xml_same_model"]
        assert same["compared"] >= 10 and same["label_agreement"] >= 0.9


def test_bench_learn_pool_measures_each_size_in_its_own_process(tmp_path):
    """`bench learn --pool`: time and peak memory per pool size for today's solver and the baseline
    revision's (unpacked from git), each in a child process; an n whose memory estimate exceeds --max-gb
    is reported as not run, not attempted: the baseline's n x n Gram at n = 6,000, not today's."""
    assert cli.main(["bench", "learn", "--pool", "300", "6000", "--max-gb", "0.3", "--out-dir", str(tmp_path),
                     "--tag", "t", "--features", "60", "--n-select", "20", "--n-test", "200"]) == 0
    out = json.loads((tmp_path / "learn-pool-t.json").read_text())
    rows = {(r["solver"], r["n"]): r for r in out["rows"]}
    assert out["sizes"]["n_features"] == 60
    small = rows["today", 300]
    assert small["run"] and small["warm_s"] > 0 and small["peak_rss_gb"] > 0.05, small
    assert 0.5 < small["mean_accuracy_at_400"] <= 1
    assert rows["today", 6000]["run"] and rows["today", 6000]["estimate_gb"] < 0.3
    root = Path(__file__).resolve().parents[1]
    if subprocess.run(["git", "-C", str(root), "cat-file", "-e", "3aafa25^{commit}"]).returncode != 0:
        assert out["solvers"] == ["today"] and "not available" in out["baseline"]
        return   # a clone without that history: today's solver alone, and the JSON says why
    assert out["solvers"] == ["today", "baseline 3aafa25"]
    old = rows["baseline 3aafa25", 300]
    # the same measurement of the same cells on the same data: the same models, to float rounding
    assert old["run"] and abs(old["mean_accuracy_at_400"] - small["mean_accuracy_at_400"]) < 0.02
    big = rows["baseline 3aafa25", 6000]
    assert not big["run"] and big["estimate_gb"] > 0.3 and "max-gb" in big["reason"]


def test_rollout_engine_beside_its_baseline_gives_the_same_outcomes():
    """`bench physics --engine c --baseline REV`: today's rollout engine and the one before the
    per-thread reductions (f1da594), each in its own process on the same episodes: bitwise the same
    outcomes (a clone without that history compares today's tree with itself, across processes)."""
    import numpy as np
    from curiojax.benchmarks import c_engine
    root = Path(__file__).resolve().parents[1]
    has = subprocess.run(["git", "-C", str(root), "cat-file", "-e", "f1da594^{commit}"]).returncode == 0
    eps = c_engine.world_episodes(c_engine.worlds()["paper"], 21, seed=5)
    row = c_engine.beside_baseline("paper", eps, "f1da594" if has else str(root), threads=2, rounds=1)
    assert row["run"] and row["identical_outcomes"], row
    assert len(row["today_s"]) == len(row["baseline_s"]) == 2 and min(row["today_s"]) > 0
    if has:   # the baseline's engine, not today's under another name
        assert row["baseline_module"] != row["today_module"]
    else:
        assert np.isfinite(row["speedup_min_over_min"])
