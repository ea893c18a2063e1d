"""What the robot sees: the analytic 3D range scanner (`scanner`), the paper's 35,100 grid features
(`featurize`) and both batched over rooms and poses (`batch`: `perceive`, `make_perceive_batch`, re-exported here)."""
from curiojax.perception.batch import Observations, PerceptionConfig, make_perceive_batch, perceive

__all__ = ["Observations", "PerceptionConfig", "make_perceive_batch", "perceive"]
