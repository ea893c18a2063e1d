"""`curiojax bench learn --quick` end to end through the command layer: the JSON it writes names the
device and measures both the grid and its scikit-learn baseline on the same data."""
import json

from curiojax import cli


def test_bench_learn_quick_writes_its_json(tmp_path):
    assert cli.main(["bench", "learn", "--quick", "--out-dir", str(tmp_path), "--tag", "t"]) == 0
    out = json.loads((tmp_path / "learn-t.json").read_text())
    assert out["benchmark"] == "learn" and out["quick"] is True
    assert {"platform", "device_kind", "device_count", "host_cpus"} <= set(out["device"])
    assert out["jax"]["candidates_per_s"] > 0 and out["sklearn_loop"]["measured"]
    assert out["sizes"]["orderings"] == 2 and out["speedup_vs_sklearn_loop"] > 0
