"""curiojax: curiosity-driven learning of traversability (Ugur et al., ICDL 2007), batched in JAX.

The public functional API, one folder per stage of the paper: world (rooms) -> perception (scan,
features, batched) -> physics (labels) -> data (datasets) -> learning (ReliefF, the online SVM, the
sweep grid) -> experiment (sweep files, runner, report) -> control (wandering); infra holds what they
share. The names below are the entry points a user needs; every module is importable by its path.
"""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("curiojax")  # one source: pyproject.toml's [project] version
except _metadata.PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
    __version__ = "0+unknown"

from curiojax.infra.errors import ConfigError
from curiojax.world.scene import RobotConfig, Scene, SceneConfig, place_robot, random_pose, random_scene
from curiojax.world.scene_json import load_scene, save_scene
from curiojax.perception.featurize import FeatureConfig, features, n_features, normals
from curiojax.perception.batch import Observations, PerceptionConfig, make_perceive_batch, perceive
from curiojax.perception.scanner import ScannerConfig, cast_rays, scan, scan_raw
from curiojax.data.file import LearnData
from curiojax.learning.grid import run_grid
from curiojax.learning.grid_config import Cell, GridConfig, Setting
from curiojax.learning.learner import SVMConfig
from curiojax.learning.relief import relieff
from curiojax.learning.stream import fit_online

__all__ = [
    "Cell", "ConfigError", "FeatureConfig", "GridConfig", "LearnData", "Observations", "PerceptionConfig", "RobotConfig",
    "SVMConfig", "ScannerConfig", "Scene", "SceneConfig", "Setting", "cast_rays", "features", "fit_online",
    "load_scene", "make_perceive_batch", "n_features", "normals", "perceive", "place_robot", "random_pose",
    "random_scene", "relieff", "run_grid", "save_scene", "scan", "scan_raw",
]
