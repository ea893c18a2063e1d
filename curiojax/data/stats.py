"""The label statistics of a dataset (`label_stats`, label_stats.json): traversable rates per action,
split and kind of the first object touched, flagged episodes and the scanner's inexact rays."""
from __future__ import annotations

import numpy as np

from curiojax.data.build import SPLITS
from curiojax.data.file import Dataset
from curiojax.world.scene import KIND_NAMES


def _rate(num, den):
    return None if den == 0 else round(float(num) / float(den), 6)


def label_stats(ds: Dataset) -> dict:
    """JSON-ready label statistics.

    traversable_rate: per action over train and test poses together, and per split; per_kind: for each
    object kind (the kind of the first object the robot touched, "none" when it touched none) the
    episodes, how many were traversable, the rate overall and per action (None where no episode);
    {"available": False} when the dataset has no first_kind. flagged: per split the poses drawn, the
    poses rejected for a flagged action (resampled) and the flagged episodes; scanner: rays beyond the
    exact budget. Rates are fractions in [0, 1].
    """
    n_actions = ds.y_train.shape[0]
    actions = list(ds.actions_deg) if ds.actions_deg is not None else list(range(n_actions))
    y_all = np.concatenate([ds.y_train, ds.y_test], axis=1)
    out = {"actions_deg": actions,
           "poses": {"train": int(ds.y_train.shape[1]), "test": int(ds.y_test.shape[1])},
           "traversable_rate": [_rate(r.sum(), r.size) for r in y_all],
           "splits": {s: {"traversable_rate": [_rate(r.sum(), r.size) for r in y]}
                      for s, y in (("train", ds.y_train), ("test", ds.y_test))}}
    infos = {"train": ds.train, "test": ds.test}
    if ds.train is None or ds.train.first_kind is None:
        out["per_kind"] = {"available": False}
    else:
        kind = np.concatenate([ds.train.first_kind, ds.test.first_kind], axis=1)  # (A, n_all)
        kinds = {}
        for code, name in [(c, n) for c, n in enumerate(KIND_NAMES)] + [(-1, "none")]:
            hit = kind == code
            kinds[name] = {"episodes": int(hit.sum()), "traversable": int((y_all * hit).sum()),
                           "rate": _rate((y_all * hit).sum(), hit.sum()),
                           "rate_by_action": [_rate((y_all[a] * hit[a]).sum(), hit[a].sum()) for a in range(n_actions)]}
        out["per_kind"] = {"available": True, "kinds": kinds}
    if ds.train is None:
        out["flagged"] = None
        return out
    out["flagged"] = {s: {"draws": i.draws, "resampled_poses": i.resampled, "flagged_episodes": i.flagged_episodes,
                          "flagged_episode_rate": _rate(i.flagged_episodes, i.draws * n_actions)}
                      for s, i in infos.items()}
    out["flagged"]["total"] = {k: sum(out["flagged"][s][k] for s in SPLITS)
                               for k in ("draws", "resampled_poses", "flagged_episodes")}
    for s, i in infos.items():
        out["splits"][s]["contact_rate"] = [_rate(c.sum(), c.size) for c in i.contact]
        out["splits"][s]["mean_displacement"] = [round(float(d.mean()), 6) for d in i.displacement]
    out["scanner"] = {"inexact_rays": int(sum(i.inexact_rays.sum() for i in infos.values())),
                      "uncertified_rays": int(sum(i.uncertified_rays.sum() for i in infos.values()))}
    return out
