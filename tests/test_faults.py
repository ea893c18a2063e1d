"""Fault injection: every bad input of the fault sweep refused in one line (exit 2, no traceback, the field
named, nothing written), and every damaged stored part recomputed, never used, with results.csv byte-
identical to an undamaged run. Synthetic npz data, no physics; one small grid compiled once."""
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from curiojax import cli
from curiojax.data.file import LearnData
from curiojax.experiment import config, parts, sweep
from curiojax.infra.errors import ConfigError
from curiojax.world import scene_json

N, N_TEST, D = 40, 20, 6
TOML = """\
[learn]
orderings = 2
checkpoints = [10, 20]
n_select = 4
neighbours = 3
seed = 1
ceiling = true

[[learn.grid]]
tau = [0.5, "none"]
n_bootstrap = [5]
"""
ROOM = '{"room": {"size": 3.0}, "objects": [%s]}'
SPHERE = '{"kind": "sphere", "size": [0.3], "xy": [0.8, 0.0]}'


def _one_error_line(capsys, rc: int, command: str) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"curiojax {command}: error: "), err
    return err


# ----------------------------------------------------------------------------------------------
# Scenes: every JSON field checked at the edge, named by its path

SCENES = [
    ('"abc"', "objects must be a list"),
    ("[5]", r"objects\[0\] must be an object"),
    ('[{"kind": "sphere", "size": 0.3, "xy": [0, 0]}]', r"objects\[0\]\.size must be a list of 1"),
    ('[{"kind": "sphere", "size": ["a"], "xy": [0, 0]}]', r"objects\[0\]\.size\[0\] must be a positive finite"),
    ('[{"kind": "box", "size": [0.2, 0.2, 0.2], "xy": [0, 0], "yaw": "abc"}]', r"objects\[0\]\.yaw must be"),
    ('[{"kind": "sphere", "size": [Infinity], "xy": [0, 0]}]', r"objects\[0\]\.size\[0\] must be a positive finite"),
    ('[{"kind": "sphere", "size": [0.2], "xy": [NaN, 0]}]', r"objects\[0\]\.xy\[0\] must be a finite"),
    ('[{"kind": "sphere", "size": [0.2], "xy": [10, 10]}]', r"objects\[0\]\.xy must be inside the room"),
    ('[{"kind": "cylinder", "size": [0.2, 0.3], "xy": [0, 0], "lying": "no"}]', r"objects\[0\]\.lying must be true or false"),
    ('[{"kind": "sphere", "size": [true], "xy": [0, 0]}]', r"objects\[0\]\.size\[0\] must be a positive finite"),
    ('[{"kind": "sphere", "size": [0.2], "xy": [0, 0]}, {"kind": "box", "size": [0.2, 0.2], "xy": [0, 0]}]',
     r"objects\[1\]\.size must be a list of 3"),
    ('[{"kind": "sphere", "size": [0.2], "xy": [0, 0], "Yaw": 1}]', r"objects\[0\] has an unknown key 'Yaw'"),
    ('[{"kind": "sphere", "size": [0.2], "xy": [0, 0], "lying": true}]', r"objects\[0\]\.lying must be false"),
]


@pytest.mark.parametrize("objects, message", SCENES)
def test_bad_scene_fields_are_named_by_their_path(objects, message):
    with pytest.raises(ConfigError, match=message):
        scene_json.scene_from_dict(json.loads('{"room": {"size": 3.0}, "objects": %s}' % objects))


@pytest.mark.parametrize("room, message", [('{"size": Infinity}', "room.size must be a positive finite"),
                                           ('{"size": 0}', "room.size must be a positive finite"),
                                           ('{"size": "3"}', "room.size must be a positive finite"),
                                           ('3.0', "room.size must be given")])
def test_bad_rooms_are_refused(room, message):
    with pytest.raises(ConfigError, match=message):
        scene_json.scene_from_dict(json.loads('{"room": %s, "objects": []}' % room))


def test_scene_file_errors_name_the_file_and_the_field(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(ROOM % '{"kind": "sphere", "size": [0.2], "xy": [NaN, 0]}')
    out = tmp_path / "scan.npz"
    err = _one_error_line(capsys, cli.main(["scan", "--scene", str(bad), "--pose", "0", "0", "0", "--save", str(out)]),
                          "scan")
    assert str(bad) in err and "objects[0].xy[0]" in err and not out.exists()
    bad.write_bytes(b"\xff\xfe{")   # not UTF-8, not JSON
    _one_error_line(capsys, cli.main(["scan", "--scene", str(bad), "--pose", "0", "0", "0", "--save", str(out)]), "scan")


@pytest.mark.parametrize("command", ["scan", "label"])
@pytest.mark.parametrize("pose, message", [(["nan", "0", "0"], "--pose must be 3 finite numbers"),
                                           (["10", "10", "0"], "--pose must be inside the room"),
                                           (["0.8", "0", "0"], "--pose 0.8 0 0 puts the robot's footprint over an object")])
def test_scan_and_label_check_the_pose(tmp_path, capsys, command, pose, message):
    room = tmp_path / "room.json"
    room.write_text(ROOM % SPHERE)
    out = tmp_path / "out.png"
    err = _one_error_line(capsys, cli.main([command, "--scene", str(room), "--pose", *pose, "--out", str(out)]), command)
    assert message in err and not out.exists()


def test_an_object_through_a_wall_is_refused_by_label_and_scanned_with_a_warning(tmp_path, capsys):
    room = tmp_path / "room.json"
    room.write_text(ROOM % '{"kind": "box", "size": [0.4, 0.4, 0.2], "xy": [1.45, 0]}')
    err = _one_error_line(capsys, cli.main(["label", "--scene", str(room), "--pose", "0", "0", "0"]), "label")
    assert "objects[0] reaches 0.15 m through a wall" in err and "penetration" in err
    out = tmp_path / "scan.npz"
    assert cli.main(["scan", "--scene", str(room), "--pose", "0", "0", "0", "--noise", "0", "--save", str(out)]) == 0
    warning = capsys.readouterr().err.strip().splitlines()
    assert warning == ["curiojax scan: warning: objects[0] reaches 0.15 m through a wall; scanned as given"]
    assert out.exists()


def test_the_command_line_introduces_itself(capsys):
    import curiojax
    from importlib import metadata
    assert curiojax.__version__ == metadata.version("curiojax")
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"curiojax {curiojax.__version__}"
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = capsys.readouterr().out
    assert "curiojax run sweeps/quick.toml" in text and "results/" in text and "sweeps/README.md" in text
    assert "parser" not in text.split("positional arguments")[0]   # a user's words, not the module's


def test_an_overlapping_pose_is_allowed_only_when_asked():
    scene = scene_json.scene_from_dict(json.loads(ROOM % SPHERE))
    assert scene_json.check_pose(scene, [0.0, 0.0, 0.0]) is True
    with pytest.raises(ConfigError, match="--allow-overlap"):
        scene_json.check_pose(scene, [0.8, 0.0, 0.0])
    assert scene_json.check_pose(scene, [0.8, 0.0, 0.0], allow_overlap=True) is False


# ----------------------------------------------------------------------------------------------
# Output destinations: refused before any work

def test_output_destinations_are_checked_first(tmp_path, capsys):
    room = tmp_path / "room.json"
    room.write_text(ROOM % SPHERE)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    scan = ["scan", "--scene", str(room), "--pose", "0", "0", "0"]
    err = _one_error_line(capsys, cli.main(scan + ["--save", str(a_file / "x.npz")]), "scan")
    assert "--save" in err and "which is a file" in err
    err = _one_error_line(capsys, cli.main(scan + ["--out", str(tmp_path)]), "scan")
    assert "--out" in err and "is a folder" in err
    toml = tmp_path / "t.toml"
    toml.write_text(TOML)
    err = _one_error_line(capsys, cli.main(["sweep", str(toml), "--dataset", str(room), "--out", str(a_file)]), "sweep")
    assert "--out" in err and "is a file" in err
    err = _one_error_line(capsys, cli.main(["report", str(a_file)]), "report")
    assert "is a file" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_a_read_only_folder_is_refused(tmp_path, capsys):
    room = tmp_path / "room.json"
    room.write_text(ROOM % SPHERE)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        err = _one_error_line(capsys, cli.main(["scan", "--scene", str(room), "--pose", "0", "0", "0", "--save",
                                                str(locked / "x.npz")]), "scan")
        assert "not writable" in err and not (locked / "x.npz").exists()
    finally:
        locked.chmod(0o755)


# ----------------------------------------------------------------------------------------------
# Datasets: refused in one line naming the file and the array, before any work

def _arrays(seed: int = 0, actions: int = 2):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(N + N_TEST, D))
    y = np.stack([X[:, a] + 0.3 * rng.normal(size=N + N_TEST) > 0 for a in range(actions)]).astype(np.int64)
    return dict(X_train=X[:N], y_train=y[:, :N], X_test=X[N:], y_test=y[:, N:])


def _damaged_npz(path: Path, how: str) -> Path:
    a = _arrays()
    if how == "no actions":
        a["y_train"], a["y_test"] = np.zeros((0, N)), np.zeros((0, N_TEST))
    elif how == "overflow":
        a["X_train"] = a["X_train"].copy()
        a["X_train"][3, 2] = 1e300
    elif how == "pickle":
        a["X_train"] = np.array([object()] * N, dtype=object)
        np.savez(path, **a, allow_pickle=True)
        return path
    np.savez(path, **a)
    if how == "bad crc":
        raw = bytearray(path.read_bytes())
        raw[300] ^= 0xFF   # inside X_train's data
        path.write_bytes(bytes(raw))
    elif how == "truncated":
        path.write_bytes(path.read_bytes()[:700])
    return path


@pytest.mark.parametrize("how, message", [
    ("no actions", "y_train must be of shape"),
    ("overflow", "X_train must be within float32's range"),
    ("bad crc", "is damaged or not an npz file"),
    ("truncated", "is damaged or not an npz file"),
    ("pickle", "not plain numbers"),
])
def test_bad_datasets_are_refused_before_any_work(tmp_path, capsys, how, message):
    path = _damaged_npz(tmp_path / "bad.npz", how)
    toml = tmp_path / "t.toml"
    toml.write_text(TOML)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # no numpy warning before the refusal
        rc = cli.main(["sweep", str(toml), "--dataset", str(path), "--out", str(out)])
    err = _one_error_line(capsys, rc, "sweep")
    assert message in err and str(path) in err and not out.exists()


# ----------------------------------------------------------------------------------------------
# Stored parts: a damaged part is reported and recomputed, never used

@pytest.fixture(scope="module")
def data() -> LearnData:
    a = _arrays(1)
    return LearnData.create(a["X_train"], a["y_train"], a["X_test"], a["y_test"])


@pytest.fixture(scope="module")
def clean(tmp_path_factory, data):
    """An undamaged run: its folder and its run hash."""
    out = tmp_path_factory.mktemp("clean") / "run"
    run = sweep.run_sweep(config.parse(TOML), data, out, log=None, progress=False)
    assert run.computed == ("action0", "action1", "ceiling")
    return out, run.hash


def _rewrite(path: Path, change, keep_checksum: bool = True) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    if not keep_checksum:   # a forger who also recomputes the checksum: only the range check is left
        arrays["checksum"] = np.str_(parts.checksum({k: v for k, v in arrays.items() if k != "checksum"}))
    np.savez(path, **arrays)


def _flip(path: Path) -> None:
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 3] ^= 0xFF
    path.write_bytes(bytes(raw))


DAMAGE = {
    "truncated": ("action1", lambda p, h: p.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2]), "unreadable"),
    "bad crc": ("action0", lambda p, h: _flip(p), "unreadable"),
    "swapped": ("action1", lambda p, h: shutil.copy(p.with_name(f"{h}-action0.npz"), p), "not the part of actions [1]"),
    "no accuracy": ("action0", lambda p, h: _rewrite(p, lambda a: a.pop("accuracy")), "no accuracy"),
    "accuracy 7": ("action1", lambda p, h: _rewrite(p, lambda a: a.update(accuracy=np.full_like(a["accuracy"], 7.0))),
                   "checksum does not match"),
    "accuracy 7, checksum redone": ("action1", lambda p, h: _rewrite(
        p, lambda a: a.update(accuracy=np.full_like(a["accuracy"], 7.0)), keep_checksum=False), "not finite numbers in [0, 1]"),
    "ceiling truncated": ("ceiling", lambda p, h: p.write_bytes(p.read_bytes()[:100]), "unreadable"),
    "ceiling of another run": ("ceiling", lambda p, h: _rewrite(p, lambda a: a.update(hash=np.str_("0" * 16)),
                                                                keep_checksum=False), "of another run"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_part_is_recomputed_and_the_tables_are_unchanged(tmp_path, data, clean, case):
    src, run_hash = clean
    name, damage, why = DAMAGE[case]
    out = tmp_path / "run"
    shutil.copytree(src, out)
    path = out / "parts" / f"{run_hash}-{name}.npz"
    damage(path, run_hash)
    (out / "results.csv").unlink()
    messages = []
    run = sweep.run_sweep(config.parse(TOML), data, out, log=messages.append, progress=False)
    assert run.computed == (name,)
    damaged = [m for m in messages if "damaged" in m]
    assert len(damaged) == 1 and f"parts/{path.name} is damaged" in damaged[0] and why in damaged[0], messages
    assert damaged[0].endswith("recomputing it")
    for table in ("results.csv", "curves.csv", "ceiling.csv"):
        assert (out / table).read_bytes() == (src / table).read_bytes(), table


def test_parts_check_their_record_shapes_and_ranges(clean):
    src, run_hash = clean
    path = src / "parts" / f"{run_hash}-action0.npz"
    spec = parts.grid_spec(run_hash, (0,), 2, 2, 2, 1, 4, N, D)
    arrays, why = parts.load(path, spec)
    assert why is None and arrays["accuracy"].shape == (1, 2, 2, 2)
    assert parts.load(path.with_name("absent.npz"), spec) == (None, None)
    assert "not the part of actions [1]" in parts.load(path, parts.grid_spec(run_hash, (1,), 2, 2, 2, 1, 4, N, D))[1]
    assert "shape" in parts.load(path, parts.grid_spec(run_hash, (0,), 3, 2, 2, 1, 4, N, D))[1]
    with np.load(path) as z:
        body = {k: z[k] for k in z.files}
    body["selected"] = np.full_like(body["selected"], D)   # a feature index beyond the data's
    body["checksum"] = np.str_(parts.checksum({k: v for k, v in body.items() if k != "checksum"}))
    assert "selected holds values that are not finite numbers in [0, 5]" in parts.problem(body, spec)
    body["selected"] = np.zeros_like(body["selected"])
    body["seconds"] = np.float64(np.inf)   # infinity is no number of seconds
    body["checksum"] = np.str_(parts.checksum({k: v for k, v in body.items() if k != "checksum"}))
    assert "seconds holds values that are not finite" in parts.problem(body, spec)
    with pytest.raises(RuntimeError, match="refusing to write"):
        parts.save(src / "never.npz", spec, {k: v for k, v in body.items() if k not in ("hash", "actions", "checksum")})
    assert not (src / "never.npz").exists()


@pytest.mark.parametrize("text, message", [
    ('{"room": {"size": 1%s}}' % ("0" * 400), "room.size must be a positive finite"),
    ('{"room": {"size": 1e-300}}', "room.size must be a positive finite"),
    ('{"room": {"size": 3, "wall_height": 2}}', "room has an unknown key 'wall_height'"),
    ('{"room": {"size": 3}, "objects": [{"kind": "sphere", "size": [1e300], "xy": [0, 0]}]}', r"objects\[0\]\.size\[0\]"),
    ('[1, 2]', "scene must be a JSON object"),
])
def test_numbers_beyond_float32_and_odd_shapes_are_refused(text, message):
    with pytest.raises(ConfigError, match=message):
        scene_json.scene_from_dict(json.loads(text))


def test_odd_files_and_paths_are_one_line_errors(tmp_path, capsys):
    room = tmp_path / "room.json"
    room.write_text('{"room": {"size": 3}, "room": {"size": 4}}')
    err = _one_error_line(capsys, cli.main(["scan", "--scene", str(room), "--pose", "0", "0", "0", "--save",
                                            str(tmp_path / "x.npz")]), "scan")
    assert "'room' is given twice" in err
    room.write_text(ROOM % SPHERE)
    err = _one_error_line(capsys, cli.main(["scan", "--scene", str(room), "--pose", "0", "0", "0", "--save",
                                            str(tmp_path / ("a" * 300) / "x.npz")]), "scan")
    assert "--save" in err
    (tmp_path / "broken").symlink_to(tmp_path / "nowhere" / "dir")
    err = _one_error_line(capsys, cli.main(["wander", "--out", str(tmp_path / "broken")]), "wander")
    assert "broken link" in err
    toml = tmp_path / "t.toml"
    toml.write_text(TOML)
    csv_file = tmp_path / "data.csv"
    csv_file.write_text("1,2,3\n")
    err = _one_error_line(capsys, cli.main(["sweep", str(toml), "--dataset", str(csv_file), "--out",
                                            str(tmp_path / "o")]), "sweep")
    assert "is not an npz file" in err


def test_a_part_of_many_actions_has_a_short_name():
    from curiojax.experiment.sweep import _part_name
    assert _part_name((3,)) == "action3" and _part_name((0, 1)) == "actions0_1"
    assert _part_name(tuple(range(80))) == "actions0-79"
