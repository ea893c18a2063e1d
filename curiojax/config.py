"""Sweep files: a TOML file with a [data] and a [learn] table, parsed into frozen, validated dataclasses.

The keys, their meaning and range are listed in the README ("Sweep files"). Every user error -- an
unknown key or table, a wrong type, a value out of range, a file that is missing or not TOML -- is a
`ConfigError` with one line naming the key (`learn.tau[2]`, `learn.grid[1].n_bootstrap[0]`) and what is
allowed, raised before anything is written.

The cells of a sweep. [learn] holds one set of cells, or `[[learn.grid]]` tables hold several; each
set crosses its `rules` with its `tau` and `n_bootstrap` lists: rule "curious" gives one cell per
(tau, n_bootstrap), "random" and "lasvm" (which ignore tau; it is stored as inf) one per n_bootstrap.
The sweep runs the union of the sets, duplicates removed, in the order they first appear.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from curiojax import learner
from curiojax.grid import SCALINGS, GridConfig, Setting
from curiojax.errors import ConfigError, check

# [data] keys and their defaults: the paper's protocol (DataConfig's keyword arguments).
DATA_DEFAULTS: dict[str, Any] = dict(train_poses=3000, test_poses=2000, objects=100, room_size=3.0, seed=0,
                                     batch=256, engine="auto")
# (key, kind, (lo, hi)) of [data]; ranges checked here so that a bad file fails before any data is drawn.
_DATA_KEYS = {
    "train_poses": (int, 2, 10_000_000),
    "test_poses": (int, 1, 10_000_000),
    "objects": (int, 1, 10_000),
    "room_size": (float, 1.0, 100.0),
    "seed": (int, 0, 2**31 - 1),
    "batch": (int, 1, 65_536),
}
ENGINES = ("auto", "mjx", "warp", "c")  # = dataset.ENGINES (not imported from there: it pulls in the physics)
_SET_KEYS = ("tau", "n_bootstrap", "rules")
_LEARN_KEYS = ("actions", "orderings", "tau", "n_bootstrap", "rules", "grid", "checkpoints", "curve_every",
               "features", "neighbours", "C", "seed", "reprocess", "lasvm_candidates", "ceiling", "part_actions", "scaling")


@dataclasses.dataclass(frozen=True)
class CellSet:
    """One set of cells: every rule crossed with n_bootstrap (and, for "curious", with tau).

    tau: curiosity thresholds (margin units, >= 0; inf = no curiosity). n_bootstrap: bootstrap sizes.
    rules: selection rules (keys of `curiojax.learner.RULES`)."""

    tau: tuple[float, ...] = (0.5,)
    n_bootstrap: tuple[int, ...] = (50,)
    rules: tuple[str, ...] = ("curious",)

    def settings(self) -> tuple[Setting, ...]:
        out = []
        for rule in self.rules:
            taus = self.tau if rule == "curious" else (math.inf,)
            out += [Setting(rule, nb, t) for t in taus for nb in self.n_bootstrap]
        return tuple(out)


@dataclasses.dataclass(frozen=True)
class LearnConfig:
    """[learn]: the grid of cells and the learner's settings (see the README for every key).

    actions: action indices, None = all of the data's. orderings: random orderings of the pool.
    sets: the cell sets (one from [learn], or one per [[learn.grid]]). checkpoints: interaction counts
    reported (boxes of the figures). curve_every: learning-curve spacing (interactions). features: m,
    clipped to the data's feature count. neighbours: ReliefF's k. C: SVM hinge weight. seed: orderings
    and LASVM draws. reprocess: greedy steps after each interaction. lasvm_candidates: candidates per
    LASVM pick. ceiling: also train the batch SVM on all candidates. part_actions: actions per part of
    the results folder (the unit of resume), None = "auto" (see `curiojax.sweep.part_size`). scaling:
    the features the SVM sees (`grid.GridConfig.scaling`: "none", "bootstrap", "pool", "minmax" or "center")."""

    actions: tuple[int, ...] | None = None
    orderings: int = 10
    sets: tuple[CellSet, ...] = (CellSet(),)
    checkpoints: tuple[int, ...] = (100, 250, 400)
    curve_every: int = 10
    features: int = 2500
    neighbours: int = 10
    C: float = 1.0
    seed: int = 0
    reprocess: int = 4
    lasvm_candidates: int = 50
    ceiling: bool = True
    part_actions: int | None = None
    scaling: str = "none"

    @property
    def settings(self) -> tuple[Setting, ...]:
        """The union of the sets' cells, duplicates removed, in order of first appearance."""
        return tuple(dict.fromkeys(s for cs in self.sets for s in cs.settings()))

    def svm(self) -> learner.SVMConfig:
        return learner.SVMConfig(C=self.C, reprocess=self.reprocess, n_candidates=self.lasvm_candidates)

    def grid(self, n_features: int) -> GridConfig:
        """The grid of `curiojax.grid` for data with n_features features (m clipped to it)."""
        return GridConfig(settings=self.settings, n_orderings=self.orderings, n_select=min(self.features, n_features),
                          relief_k=self.neighbours, report_at=self.checkpoints, curve_every=self.curve_every,
                          svm=self.svm(), scaling=self.scaling)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep file. data: [data] as DataConfig keyword arguments (defaults filled in).
    learn: [learn]. text: the file as read (written verbatim to the results folder). name: its stem."""

    data: tuple[tuple[str, Any], ...]
    learn: LearnConfig
    text: str = ""
    name: str = "sweep"

    @property
    def data_kwargs(self) -> dict[str, Any]:
        return dict(self.data)

    def to_dict(self) -> dict:
        """JSON-ready (inf written as the string "inf")."""
        learn = dataclasses.asdict(self.learn)
        learn["actions"] = "all" if self.learn.actions is None else list(self.learn.actions)
        learn["sets"] = [dict(tau=[_tau_out(t) for t in s.tau], n_bootstrap=list(s.n_bootstrap), rules=list(s.rules))
                         for s in self.learn.sets]
        learn["checkpoints"] = list(self.learn.checkpoints)
        learn["cells"] = [dict(rule=s.rule, n_bootstrap=s.n_bootstrap, tau=_tau_out(s.tau)) for s in self.learn.settings]
        return dict(data=self.data_kwargs, learn=learn)


def _tau_out(t: float) -> float | str:
    return "inf" if math.isinf(t) else t


def learn_hash(cfg: SweepConfig, data_id: str) -> str:
    """Hash (16 hex digits) of the [learn] table and the data's identity: the key of a results folder's
    parts. [data] enters through data_id (the dataset's own hash, or the hash of a user's file)."""
    blob = json.dumps(dict(learn=cfg.to_dict()["learn"], data=data_id), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------
# Parsing

def load(path: str | Path) -> SweepConfig:
    """Read and validate a sweep file; ConfigError (one line) on any problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot be read ({e})") from None
    return parse(text, name=path.stem, source=str(path))


def parse(text: str, name: str = "sweep", source: str = "sweep file") -> SweepConfig:
    """Parse the TOML text of a sweep file."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source} is not valid TOML: {' '.join(str(e).split())}") from None
    _known(raw, ("data", "learn"), "", "table")
    for table in ("data", "learn"):
        check(isinstance(raw.get(table, {}), dict), table, "a table", raw.get(table))
    return SweepConfig(data=tuple(_parse_data(raw.get("data", {})).items()), learn=_parse_learn(raw.get("learn", {})),
                       text=text, name=name)


def _parse_data(t: dict) -> dict[str, Any]:
    _known(t, tuple(_DATA_KEYS) + ("engine",), "data.")
    out = dict(DATA_DEFAULTS)
    if "engine" in t:
        check(t["engine"] in ENGINES, "data.engine", " or ".join(f'"{e}"' for e in ENGINES), t["engine"])
        out["engine"] = t["engine"]
    for key, (kind, lo, hi) in _DATA_KEYS.items():
        if key in t:
            v = _int(t[key], f"data.{key}", lo, hi) if kind is int else _float(t[key], f"data.{key}", lo, hi)
            out[key] = v
    return out


def _parse_learn(t: dict) -> LearnConfig:
    _known(t, _LEARN_KEYS, "learn.")
    d = LearnConfig()
    kw: dict[str, Any] = {}
    if "actions" in t:
        a = t["actions"]
        if a == "all":
            kw["actions"] = None
        else:
            check(isinstance(a, list) and len(a) > 0, "learn.actions", '"all" or a non-empty list of action indices', a)
            kw["actions"] = tuple(_int(v, f"learn.actions[{i}]", 0, 1023) for i, v in enumerate(a))
            check(len(set(kw["actions"])) == len(a), "learn.actions", "a list without repeats", a)
    kw["orderings"] = _int(t.get("orderings", d.orderings), "learn.orderings", 1, 100_000)
    top = {k: t[k] for k in _SET_KEYS if k in t}
    if "grid" in t:
        g = t["grid"]
        check(isinstance(g, list) and len(g) > 0 and all(isinstance(x, dict) for x in g), "learn.grid",
               "a non-empty list of tables ([[learn.grid]])", g)
        check(not ({"tau", "n_bootstrap"} & set(top)), "learn." + next(iter({"tau", "n_bootstrap"} & set(top)), ""),
               "given in each [[learn.grid]] table when [[learn.grid]] is used, not in [learn]", top)
        # learn.rules, when given next to [[learn.grid]], is the default of each table's rules.
        kw["sets"] = tuple(_parse_set({"rules": top.get("rules", ["curious"]), **x}, f"learn.grid[{i}].")
                           for i, x in enumerate(g))
    else:
        kw["sets"] = (_parse_set(top, "learn."),)
    c = t.get("checkpoints", list(d.checkpoints))
    check(isinstance(c, list) and len(c) > 0, "learn.checkpoints", "a non-empty list of interaction counts", c)
    kw["checkpoints"] = tuple(_int(v, f"learn.checkpoints[{i}]", 1, 10_000_000) for i, v in enumerate(c))
    check(all(a < b for a, b in zip(kw["checkpoints"], kw["checkpoints"][1:])), "learn.checkpoints",
           "strictly increasing", c)
    kw["curve_every"] = _int(t.get("curve_every", d.curve_every), "learn.curve_every", 1, 10_000_000)
    kw["features"] = _int(t.get("features", d.features), "learn.features", 1, 10_000_000)
    kw["neighbours"] = _int(t.get("neighbours", d.neighbours), "learn.neighbours", 1, 10_000)
    kw["C"] = _float(t.get("C", d.C), "learn.C", 0.0, math.inf, open_lo=True)
    check(math.isfinite(kw["C"]), "learn.C", "a finite number > 0", kw["C"])
    kw["seed"] = _int(t.get("seed", d.seed), "learn.seed", 0, 2**31 - 1)
    kw["reprocess"] = _int(t.get("reprocess", d.reprocess), "learn.reprocess", 0, 1000)
    kw["lasvm_candidates"] = _int(t.get("lasvm_candidates", d.lasvm_candidates), "learn.lasvm_candidates", 1, 100_000)
    ceiling = t.get("ceiling", d.ceiling)
    check(isinstance(ceiling, bool), "learn.ceiling", "true or false", ceiling)
    kw["ceiling"] = ceiling
    pa = t.get("part_actions", "auto")
    check(pa == "auto" or (isinstance(pa, int) and not isinstance(pa, bool) and 1 <= pa <= 1023),
           "learn.part_actions", '"auto" or an integer in 1..1023', pa)
    kw["part_actions"] = None if pa == "auto" else pa
    scaling = t.get("scaling", d.scaling)
    check(scaling in SCALINGS, "learn.scaling", " or ".join(f'"{v}"' for v in SCALINGS), scaling)
    kw["scaling"] = scaling
    return LearnConfig(**kw)


def _parse_set(t: dict, prefix: str) -> CellSet:
    if prefix != "learn.":
        _known(t, _SET_KEYS, prefix)
    d = CellSet()
    rules = t.get("rules", list(d.rules))
    check(isinstance(rules, list) and len(rules) > 0, f"{prefix}rules", f"a non-empty list of {sorted(learner.RULES)}",
           rules)
    for i, r in enumerate(rules):
        check(isinstance(r, str) and r in learner.RULES, f"{prefix}rules[{i}]", f"one of {sorted(learner.RULES)}", r)
    tau = t.get("tau", list(d.tau))
    check(isinstance(tau, list) and len(tau) > 0, f"{prefix}tau", 'a non-empty list of numbers >= 0, inf or "none"', tau)
    taus = []
    for i, v in enumerate(tau):
        if v == "none":  # no curiosity: interact with every candidate
            taus.append(math.inf)
        else:
            check(_is_number(v) and v >= 0, f"{prefix}tau[{i}]", 'a number >= 0, inf or "none"', v)
            taus.append(float(v))
    nb = t.get("n_bootstrap", list(d.n_bootstrap))
    check(isinstance(nb, list) and len(nb) > 0, f"{prefix}n_bootstrap", "a non-empty list of integers >= 1", nb)
    nbs = tuple(_int(v, f"{prefix}n_bootstrap[{i}]", 1, 10_000_000) for i, v in enumerate(nb))
    return CellSet(tau=tuple(dict.fromkeys(taus)), n_bootstrap=tuple(dict.fromkeys(nbs)),
                   rules=tuple(dict.fromkeys(rules)))


def check_fits(learn: LearnConfig, n_train: int, n_actions: int, where: str = "the data") -> None:
    """The data-dependent checks: every n_bootstrap below the pool size, action indices in range."""
    for i, cs in enumerate(learn.sets):
        prefix = "learn." if len(learn.sets) == 1 else f"learn.grid[{i}]."
        for j, nb in enumerate(cs.n_bootstrap):
            check(nb < n_train, f"{prefix}n_bootstrap[{j}]",
                   f"below the number of training candidates ({n_train} in {where})", nb)
    for i, a in enumerate(learn.actions or ()):
        check(a < n_actions, f"learn.actions[{i}]", f"an action index in 0..{n_actions - 1} ({where})", a)


# ----------------------------------------------------------------------------------------------
# Checks; each raises a one-line ConfigError.

def _known(t: dict, allowed: tuple[str, ...], prefix: str, what: str = "key") -> None:
    for k in t:
        if k not in allowed:
            raise ConfigError(f"{prefix}{k} is not a known {what}; allowed: {', '.join(allowed)}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and not (isinstance(v, float) and math.isnan(v))


def _int(v, key: str, lo: int, hi: int) -> int:
    check(isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi, key, f"an integer in {lo}..{hi}", v)
    return int(v)


def _float(v, key: str, lo: float, hi: float, open_lo: bool = False) -> float:
    ok = _is_number(v) and (v > lo if open_lo else v >= lo) and v <= hi
    rng = f"> {lo:g}" if open_lo and math.isinf(hi) else f"in [{lo:g}, {hi:g}]"
    check(ok, key, f"a number {rng}", v)
    return float(v)
