"""Using the affordances: a priority controller that wanders a cluttered room (the paper's Fig. 7).

`classifiers`: the per-action affordance classifiers, their training and their file. `wander`: the
controller, a pure, jitted function of (classifiers, scene, pose, key) -> Trajectory, and its metrics.
`comparison`: the controllers run in the same random rooms and summarised (`compare`). The names below
are re-exported so that `from curiojax import control` reaches them all.
"""
from curiojax.control.classifiers import (CLASSIFIERS_FILE, CLASSIFIERS_FORMAT, Classifiers, load_classifiers,
                                          save_classifiers, train_classifiers)
from curiojax.control.comparison import CONTROLLERS, _rooms_runner, compare, compare_table, random_rooms, run_rooms
from curiojax.control.metrics import Metrics, metrics, metrics_json
from curiojax.control.room import (apply_outcome, missed_objects, moved_objects, near_robot, overflows, simulated_mask,
                                   turn_in_place, yaw_of)
from curiojax.control.wander import (POLICIES, Step, TURN_IN_PLACE, Trajectory, WANDER_VERSION, WanderConfig,
                                     WanderState, choose, failed_from_state, final_scene, make_wander, priority_groups,
                                     priority_order)

__all__ = [
    "CLASSIFIERS_FILE", "CLASSIFIERS_FORMAT", "Classifiers", "load_classifiers", "save_classifiers",
    "train_classifiers",
    "POLICIES", "TURN_IN_PLACE", "WANDER_VERSION", "Metrics", "Step", "Trajectory", "WanderConfig", "WanderState",
    "apply_outcome", "choose", "failed_from_state", "final_scene", "make_wander", "metrics", "metrics_json",
    "missed_objects", "moved_objects", "near_robot", "overflows", "priority_groups", "priority_order",
    "simulated_mask", "turn_in_place", "yaw_of",
    "CONTROLLERS", "_rooms_runner", "compare", "compare_table", "random_rooms", "run_rooms",
]
