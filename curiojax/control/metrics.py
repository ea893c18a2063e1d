"""The numbers of a wander run (`Metrics`, from a `Trajectory`): stalls, distance, nothing-afforded
steps, objects pushed and what the robot touched first, per room; `metrics_json` for compare.json."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.control.wander import TURN_IN_PLACE, Trajectory
from curiojax.world import scene as sc


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """A run's numbers (`metrics`), () or (K,) arrays; vmap adds a room axis. Counts are over the T steps.

    steps; distance (m, robot x-y travel in all) and distance_per_action; action_counts (A + 1,): per
    action, then nothing-afforded turns in place; no_affordance, stuck, flagged (missed among them, and
    overflow among those); stalls and stalls_per_100 (per 100 steps); stalls_against_objects (the robot
    touched an object it did not move) and its split stalls_by_kind (4,) by the first kind touched,
    stalls_against_walls; push_events (object pushes, summed over steps), pushed_by_kind (4,) of them by
    kind, objects_pushed (distinct objects pushed at least once) and objects_pushed_by_kind (4,). Spheres
    and lying cylinders are where the robot drives through (it cannot drive over anything), so their
    pushes are the 'driven through' counts.
    """

    steps: jax.Array
    distance: jax.Array
    distance_per_action: jax.Array
    action_counts: jax.Array
    no_affordance: jax.Array
    stuck: jax.Array
    flagged: jax.Array
    missed: jax.Array
    overflow: jax.Array
    stalls: jax.Array
    stalls_per_100: jax.Array
    stalls_against_objects: jax.Array
    stalls_by_kind: jax.Array
    stalls_against_walls: jax.Array
    push_events: jax.Array
    pushed_by_kind: jax.Array
    objects_pushed: jax.Array
    objects_pushed_by_kind: jax.Array


def metrics(traj: Trajectory, n_actions: int) -> Metrics:
    """The `Metrics` of one run (jnp; vmap over a batch of Trajectories adds a room axis)."""
    T = traj.action.shape[-1]
    kinds = jnp.arange(4)
    hist = jnp.sum(traj.action[..., None] == jnp.concatenate([jnp.arange(n_actions), jnp.array([TURN_IN_PLACE])]),
                   axis=-2)
    stall_obj = traj.stalled & (traj.first_kind >= 0)
    kind_hit = traj.first_kind[..., None] == kinds                                        # (T, 4)
    onehot = (traj.kind[..., None] == kinds) & traj.valid[..., None]                      # (N, 4)
    pushes = traj.pushed.astype(jnp.int32)                                                # (T, N)
    ever = jnp.any(traj.pushed, axis=-2)                                                  # (N,)
    stalls = jnp.sum(traj.stalled, -1)
    dist = jnp.sum(traj.distance, -1)
    return Metrics(
        steps=jnp.full_like(stalls, T), distance=dist, distance_per_action=dist / T, action_counts=hist,
        no_affordance=jnp.sum(traj.no_affordance, -1), stuck=jnp.sum(traj.stuck, -1),
        flagged=jnp.sum(traj.flagged, -1), missed=jnp.sum(traj.missed, -1), overflow=jnp.sum(traj.overflow, -1),
        stalls=stalls,
        stalls_per_100=100.0 * stalls / T,
        stalls_against_objects=jnp.sum(stall_obj, -1),
        stalls_by_kind=jnp.sum(stall_obj[..., None] & kind_hit, -2),
        stalls_against_walls=jnp.sum(traj.stalled & (traj.first_kind < 0), -1),
        push_events=jnp.sum(pushes, (-2, -1)),
        pushed_by_kind=jnp.sum(jnp.sum(pushes, -2)[..., None] * onehot, -2),
        objects_pushed=jnp.sum(ever, -1), objects_pushed_by_kind=jnp.sum(ever[..., None] & onehot, -2))


def metrics_json(m: Metrics, angles_deg) -> dict:
    """One run's `metrics` (unbatched) as plain JSON, fields in `Metrics` order: named actions and kinds."""
    kinds = {name: i for i, name in enumerate(sc.KIND_NAMES)}
    values = {f.name: np.asarray(getattr(m, f.name)) for f in dataclasses.fields(m)}
    out = {k: (float(v) if v.dtype.kind == "f" else int(v)) for k, v in values.items() if v.ndim == 0}
    out["distance"] = round(out["distance"], 4)
    out["distance_per_action"] = round(out["distance_per_action"], 4)
    out["stalls_per_100"] = round(out["stalls_per_100"], 3)
    h = values["action_counts"]
    out["actions_taken"] = {**{f"{a:+g} deg": int(h[i]) for i, a in enumerate(angles_deg)},
                            "turn in place (nothing afforded)": int(h[-1])}
    for key in ("stalls_by_kind", "pushed_by_kind", "objects_pushed_by_kind"):
        out[key] = {name: int(values[key][i]) for name, i in kinds.items()}
    out["spheres_pushed"] = out["objects_pushed_by_kind"]["sphere"]
    out["lying_cylinders_pushed"] = out["objects_pushed_by_kind"]["lying cylinder"]
    return out
