"""curiojax: curiosity-driven learning of traversability (Ugur et al., ICDL 2007), batched in JAX.

The public functional API, one stage per module: scene -> scan -> features -> perceive (batched),
and the learning core relief -> learner -> grid.
"""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("curiojax")  # one source: pyproject.toml's [project] version
except _metadata.PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
    __version__ = "0+unknown"

from curiojax.errors import ConfigError
from curiojax.featurize import FeatureConfig, features, n_features, normals
from curiojax.grid import Cell, GridConfig, LearnData, Setting, run_grid
from curiojax.learner import SVMConfig, fit_online
from curiojax.perception import Observations, PerceptionConfig, make_perceive_batch, perceive
from curiojax.relief import relieff
from curiojax.scanner import ScannerConfig, cast_rays, scan, scan_raw
from curiojax.scene import RobotConfig, Scene, SceneConfig, place_robot, random_pose, random_scene
from curiojax.scene_json import load_scene, save_scene

__all__ = [
    "Cell", "ConfigError", "FeatureConfig", "GridConfig", "LearnData", "Observations", "PerceptionConfig", "RobotConfig",
    "SVMConfig", "ScannerConfig", "Scene", "SceneConfig", "Setting", "cast_rays", "features", "fit_online",
    "load_scene", "make_perceive_batch", "n_features", "normals", "perceive", "place_robot", "random_pose",
    "random_scene", "relieff", "run_grid", "save_scene", "scan", "scan_raw",
]
