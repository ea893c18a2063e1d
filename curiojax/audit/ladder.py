"""The learnability ladder of a dataset: how much of each action's label can be read, rung by rung.

`run_audit(ds, learn, physics, AuditConfig(), key) -> dict` (JSON-ready), per action:
- the labels: traversable rate (train, test) and per kind of the first object touched, also split by
  where the robot touched it: before it had made the success distance (success_fraction * expected, the
  contacts that can decide the label) or after (the action had already succeeded);
- **majority**: always answering the training pool's commoner label (the floor);
- **linear**: the batch linear SVM ceiling on all training candidates (`batch_ceiling`: the
  grid's ReliefF -> scale stages, then `batch_svm`, with `learn`'s n_select, neighbours, C and scaling);
- **probe**: the optax MLP on all features (`audit.probe`): the best a flexible model reads from a scan;
- **oracle**: the room's true geometry (`audit.oracle`): the best any perception could do;
- the contact angle: per kind of the first object touched, the C labels split by the oracle's angle of
  that first contact off head-on (< 30°, 30-60°, > 60°; where C and the oracle name the same kind): a
  blocking object grazed lets the robot slide past, one met head-on stops it;
- **repeatability**: C mj_step labels of test poses against the same poses moved by `shift` m and
  turned by `turn_deg` (random signs): how sharp the labels themselves are.
Each rung is scored on the test room by accuracy, balanced accuracy and ROC AUC (`curiojax.learning.scores`);
the oracle and the majority give no ranking, so their AUC is that of their 0/1 answers.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax.audit.probe import ProbeConfig, fit_probe
from curiojax.experiment.ceiling import batch_ceiling
from curiojax.infra.spec import key, validate
from curiojax.learning import scores
from curiojax.world.scene import KIND_NAMES


@dataclasses.dataclass(frozen=True)
class AuditConfig:
    """What the audit runs beyond the labels. probe: the MLP. repeat_poses: test poses re-simulated for
    repeatability (0: skip); shift (m) and turn_deg (deg): their perturbation. oracle: run the
    geometric oracle."""

    probe: ProbeConfig = ProbeConfig()
    repeat_poses: int = key(64, "test poses re-simulated (C mj_step) for repeatability; 0: skip", lo=0, hi=100_000)
    shift: float = key(0.001, "pose shift (m) of the repeatability rung, each of x and y", lo=0.0, hi=0.1)
    turn_deg: float = key(0.5, "pose turn (deg) of the repeatability rung", lo=0.0, hi=10.0)
    oracle: bool = key(True, "run the geometric oracle (needs the rooms of a built dataset)")

    def __post_init__(self):
        validate(self, "audit.")


def _rate(y) -> float:
    return float(np.mean(y)) if np.size(y) else float("nan")


def _kind_rates(y, is_kind, travel, goal) -> dict:
    """{"episodes", "rate"} of y (n,) where is_kind (n,), and with travel (n,) (m at the first touch) the
    same for "before" (travel < goal, m) and "after"."""
    rate = lambda m: {"episodes": int(m.sum()), "rate": _rate(y[m]) if m.any() else None}
    out = rate(is_kind)
    if travel is not None:
        out["before"], out["after"] = rate(is_kind & (travel < goal)), rate(is_kind & (travel >= goal))
    return out


def majority(y_train: np.ndarray, n_test: int) -> np.ndarray:
    """(n_test,) decision values of always answering the commoner label of y_train (n,)."""
    return np.full(n_test, 1.0 if np.mean(y_train) >= 0.5 else -1.0)


CONTACT_BINS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))  # (deg) the first contact's angle off head-on


def contact_split(kind_c, kind_o, closing, y) -> list[dict]:
    """Per action, {kind name: {"0-30" / "30-60" / "60-90": {"episodes", "rate"}}}: the traversable rate of
    y (A, n) where the C first kind kind_c (A, n; -1 to leave an episode out) equals the oracle's kind_o
    and the oracle's first contact (closing rate, (A, n), NaN: none in the drive) is that many degrees off
    head-on."""
    angle = np.degrees(np.arccos(np.clip(np.nan_to_num(closing, nan=-1.0), -1.0, 1.0)))   # NaN -> 180
    out = []
    for a in range(len(y)):
        per = {}
        for c, name in enumerate(KIND_NAMES):
            same = (kind_c[a] == c) & (kind_o[a] == c)
            per[name] = {}
            for lo, hi in CONTACT_BINS:
                m = same & (angle[a] >= lo) & ((angle[a] < hi) if hi < 90 else (angle[a] <= hi))
                per[name][f"{lo:g}-{hi:g}"] = {"episodes": int(m.sum()), "rate": _rate(y[a][m]) if m.any() else None}
        out.append(per)
    return out


def repeatability(ds, physics: ph.PhysicsConfig, n: int, shift: float, turn_deg: float, rng: jax.Array) -> dict:
    """C labels of the first n test poses, as they are and perturbed: {"poses", "agreement" (A,) the
    fraction of unchanged labels, "stored_agreement" (A,) the unperturbed C labels against the stored
    ones (1.0 when the dataset was built with engine "c")}."""
    info = ds.test
    n = min(n, len(info.poses))
    poses = np.asarray(info.poses[:n], np.float32)
    signs = np.asarray(jax.random.rademacher(rng, (n, 3)), np.float32)
    moved = poses + signs * np.array([shift, shift, math.radians(turn_deg)], np.float32)
    angles = jnp.deg2rad(jnp.asarray(physics.angles_deg, jnp.float32))
    scene = jax.tree.map(jnp.asarray, info.scene)

    def episodes(p, present):
        here = dataclasses.replace(scene, valid=scene.valid & present)
        return jax.vmap(ph.make_episode, in_axes=(None, None, 0, None))(here, p, angles, physics)

    make = jax.jit(jax.vmap(episodes))
    present = jnp.asarray(info.present[:n])
    with ph.RolloutEngine(physics) as pool:   # the C engine of the datasets
        base = pool.outcomes(jax.tree.map(np.asarray, make(jnp.asarray(poses), present)))
        pert = pool.outcomes(jax.tree.map(np.asarray, make(jnp.asarray(moved), present)))
    a, b = base.traversable.T, pert.traversable.T                     # (A, n)
    ok = ~(base.flagged.T | pert.flagged.T)
    agree = [float(np.mean(a[i][ok[i]] == b[i][ok[i]])) if ok[i].any() else None for i in range(len(a))]
    stored = (ds.y_test[:, :n] == 1)
    return {"poses": n, "agreement": agree,
            "stored_agreement": [float(np.mean(a[i] == stored[i])) for i in range(len(a))]}


def run_audit(ds, learn, physics: ph.PhysicsConfig | None, config: AuditConfig = AuditConfig(),
              rng: jax.Array | None = None) -> dict:
    """The ladder of every action of a dataset (`file.Dataset`; a user's plain npz gives the learnt
    rungs only). learn: a `config.LearnConfig` (the linear ceiling's settings). physics: the dataset's
    `PhysicsConfig` (None: no repeatability rung). rng: the probe's and the perturbations' key."""
    rng = jax.random.key(0) if rng is None else rng
    k_probe, k_repeat = jax.random.split(rng)
    data = ds.learn_data()
    n_actions = ds.y_train.shape[0]
    actions = tuple(range(n_actions))
    d = ds.X_train.shape[1]
    ceiling = batch_ceiling(data, actions, min(learn.n_select, d), learn.neighbours, learn.svm(), learn.scaling,
                                  learn.ceiling_passes)
    probe = fit_probe(ds.X_train, ds.y_train, ds.X_test, config.probe, k_probe)
    phys = physics or ph.PhysicsConfig()
    goal = phys.success_fraction * phys.expected
    oracle = contact = None
    if config.oracle and ds.test is not None:
        from curiojax.audit.oracle import oracle_outcomes
        splits = [(s, y) for s, y in ((ds.train, ds.y_train), (ds.test, ds.y_test)) if s is not None]
        outs = [oracle_outcomes(s.scene, s.poses, s.present, phys) for s, _ in splits]
        oracle = outs[-1].traversable
        if all(s.first_kind is not None for s, _ in splits):
            joined = lambda arrays: np.concatenate(arrays, 1)
            kind_c = joined([s.first_kind for s, _ in splits])
            if all(s.first_travel is not None for s, _ in splits):  # the contacts that could decide the label
                kind_c = np.where(joined([s.first_travel for s, _ in splits]) < goal, kind_c, -1)
            contact = contact_split(kind_c, joined([o.first_kind for o in outs]), joined([o.closing for o in outs]),
                                    joined([y for _, y in splits]))
    repeat = None
    if physics is not None and ds.test is not None and config.repeat_poses > 0:
        repeat = repeatability(ds, physics, config.repeat_poses, config.shift, config.turn_deg, k_repeat)
    angles = list(ds.actions_deg) if ds.actions_deg is not None else [None] * n_actions
    # per action, both rooms' episodes (A, n_train + n_test): the labels, first kinds and travels
    both = ds.train is not None and ds.train.first_kind is not None
    y_both = np.concatenate([ds.y_train, ds.y_test], 1)
    kinds = np.concatenate([ds.train.first_kind, ds.test.first_kind], 1) if both else None
    travels = np.concatenate([ds.train.first_travel, ds.test.first_travel], 1) \
        if both and ds.train.first_travel is not None and ds.test.first_travel is not None else None
    out = []
    for a in actions:
        y, y_test = ds.y_train[a], ds.y_test[a]
        entry = {"action": a, "angle_deg": angles[a],
                 "traversable_rate": {"train": _rate(y), "test": _rate(y_test)},
                 "rungs": {"majority": scores.scores(y_test, majority(y, len(y_test))),
                           "linear": scores.scores(y_test, ceiling["decision"][a]),
                           "probe": scores.scores(y_test, probe[a])}}
        if oracle is not None:
            entry["rungs"]["oracle"] = scores.scores(y_test, np.where(oracle[a], 1.0, -1.0))
        if kinds is not None:
            entry["per_kind"] = {name: _kind_rates(y_both[a], kinds[a] == c, None if c < 0 or travels is None
                                                   else travels[a], goal)
                                 for c, name in list(enumerate(KIND_NAMES)) + [(-1, "none")]}
        if contact is not None:
            entry["per_kind_contact"] = contact[a]
        if repeat is not None:
            entry["repeatability"] = {"agreement": repeat["agreement"][a],
                                      "stored_agreement": repeat["stored_agreement"][a], "poses": repeat["poses"]}
        out.append(entry)
    return {"actions": out, "success_distance_m": goal, "pool": int(ds.X_train.shape[0]), "test": int(ds.X_test.shape[0]), "features": d,
            "linear": {"n_select": min(learn.n_select, d), "neighbours": learn.neighbours, "C": learn.C,
                       "scaling": learn.scaling, "converged": ceiling["converged"].tolist()},
            "probe": dataclasses.asdict(config.probe),
            "repeatability": None if repeat is None else {"shift_m": config.shift, "turn_deg": config.turn_deg}}


RUNGS = ("majority", "linear", "probe", "oracle")


def audit_md(result: dict, title: str) -> str:
    """audit.md: one table per action (rungs x accuracy, balanced accuracy, AUC), the label rates."""
    fmt = lambda v: "" if v is None else f"{100 * v:.1f}"
    md = [f"# Learnability audit: {title}\n",
          f"{result['pool']} training candidates, {result['test']} test poses, {result['features']} features. "
          "Scores on the test room, in percent. majority: always the training pool's commoner label; linear: "
          "the batch linear SVM on all training candidates (the sweep's ceiling); probe: an MLP on all "
          "features; oracle: the room's true geometry.\n"]
    for e in result["actions"]:
        angle = "" if e["angle_deg"] is None else f" ({e['angle_deg']:+g}°)"
        tr = e["traversable_rate"]
        md.append(f"## Action {e['action']}{angle}\n\nTraversable: {fmt(tr['train'])}% of the training pool, "
                  f"{fmt(tr['test'])}% of the test poses.\n")
        md.append("| rung | accuracy | balanced accuracy | ROC AUC |\n|---|---|---|---|")
        md += [f"| {r} | {fmt(s['accuracy'])} | {fmt(s['balanced_accuracy'])} | {fmt(s['auc'])} |"
               for r, s in e["rungs"].items()]
        if "per_kind" in e:
            split = any("before" in v for v in e["per_kind"].values())
            goal = result["success_distance_m"]
            head = f" before {goal:.2f} m: episodes | traversable (%) | after: episodes | traversable (%) |" if split else ""
            md.append("\n| first touched | episodes | traversable (%) |" + head + "\n|---|---|---|"
                      + ("---|---|---|---|" if split else ""))
            for k, v in e["per_kind"].items():
                more = "".join(f" {v[w]['episodes']} | {fmt(v[w]['rate'])} |" for w in ("before", "after")) \
                    if "before" in v else (" | | | |" if split else "")
                md.append(f"| {k} | {v['episodes']} | {fmt(v['rate'])} |" + more)
        if "per_kind_contact" in e:
            bins = [f"{lo:g}-{hi:g}" for lo, hi in CONTACT_BINS]
            md.append(f"\n| first touched before {result['success_distance_m']:.2f} m, by the contact's angle off head-on | " + " | ".join(f"{b}°" for b in bins)
                      + " |\n|---|" + "---|" * len(bins))
            md += [f"| {k} | " + " | ".join(f"{fmt(v[b]['rate'])} ({v[b]['episodes']})" for b in bins) + " |"
                   for k, v in e["per_kind_contact"].items()]
        if "repeatability" in e:
            r = e["repeatability"]
            md.append(f"\nRepeatability: {fmt(r['agreement'])}% of {r['poses']} test poses keep their C label "
                      f"when moved by {result['repeatability']['shift_m'] * 1000:g} mm and turned by "
                      f"{result['repeatability']['turn_deg']:g}°; the unmoved C labels match the stored ones on "
                      f"{fmt(r['stored_agreement'])}%.")
        md.append("")
    return "\n".join(md) + "\n"
