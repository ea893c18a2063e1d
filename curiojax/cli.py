"""The `curiojax` command line: the parser and `main`. A user error prints one line and exits with
code 2, without a traceback. What the tool does, for its user, is DESCRIPTION (`curiojax --help`)."""
from __future__ import annotations

import argparse
import importlib
import sys

from curiojax import __version__
from curiojax.commands.bench import NAMES as BENCHMARKS
from curiojax.infra import compile_cache
from curiojax.infra.errors import ConfigError
from curiojax.learning.grid_config import GridConfig, SCALINGS

DESCRIPTION = """\
Reproduces and sweeps Ugur et al., "Curiosity-driven learning of traversability affordance on a mobile
robot" (ICDL 2007): random rooms, 3D range scans and their 35,100 features, MuJoCo physics labels of
seven actions, an online SVM that interacts only where it is unsure (curiosity), and the paper's
Fig. 5 / Fig. 6 sweeps with a report.

Start with the main job, which builds a small dataset, runs the sweep and writes figures and a report
to results/quick/ (about two minutes on two CPU cores):

    curiojax run sweeps/quick.toml

sweeps/ holds the sweep files (paper.toml is the paper at full scale; sweeps/README.md lists every
key), results/ the committed findings, and `curiojax COMMAND --help` the options of each command."""

ENGINE_ALIASES = {"jax": "mjx"}  # the MJX engine's older spelling (PhysicsConfig.impl "jax", --physics-impl jax)


def _command(module: str, name: str = "main"):
    """The handler `curiojax.commands.<module>.<name>`, imported only when its subcommand runs (so that
    `curiojax scan` never imports MuJoCo)."""
    def handler(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(f"curiojax.commands.{module}"), name)(args)
    return handler


def _engine(value: str) -> str:
    return ENGINE_ALIASES.get(value, value)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="curiojax", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"curiojax {__version__}")
    parser.add_argument("--distributed", action="store_true",
                        help="multi-host: call jax.distributed.initialize() first, with the three options below "
                             "or, left out, what SLURM / Open MPI / TPU give it (see curiojax/infra/shard.py)")
    parser.add_argument("--coordinator", help="with --distributed: HOST:PORT of process 0")
    parser.add_argument("--num-processes", type=int, help="with --distributed: processes in all")
    parser.add_argument("--process-id", type=int, help="with --distributed: this process's index")
    parser.add_argument("--compile-cache", metavar="DIR",
                        help="folder of the compiled programs kept between runs (default $CURIOJAX_COMPILE_CACHE, "
                             "else ~/.cache/curiojax; none: keep nothing); safe to delete")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("scan", help="draw a room and its range scan, or save a raw scan of a JSON scene")
    p.add_argument("--seed", type=int, default=0, help="random room and pose (ignored with --scene)")
    p.add_argument("--scene", help="JSON scene file (see README)")
    p.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "YAW"), help="robot pose: m, m, rad")
    p.add_argument("--noise", type=float, help="range noise std (m); default: the scanner's 0.005")
    p.add_argument("--objects", type=int, default=100, help="object slots of a random room")
    p.add_argument("--room-size", type=float, default=3.0, help="side of a random room (m)")
    p.add_argument("--channel", type=int, default=2, help="feature channel to draw (0..38; 2 = mean range)")
    p.add_argument("--out", help="PNG picture to write")
    p.add_argument("--save", help="npz file for the raw ranges, ray origins and directions")
    p.add_argument("--allow-overlap", action="store_true",
                   help="with --scene: scan from a pose whose footprint overlaps an object or a wall (else refused)")
    p.set_defaults(func=_command("scan"))

    p = sub.add_parser("label", help="traversability labels of the seven actions, simulated in MuJoCo")
    p.add_argument("--scene", help="JSON scene file (see README); prints the labels as JSON on stdout")
    p.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "YAW"), help="robot pose: m, m, rad")
    p.add_argument("--seed", type=int, default=0, help="random room and pose (ignored with --scene)")
    p.add_argument("--slots", type=int, nargs=3, default=None, metavar=("BOXES", "SPHERES", "CYLINDERS"),
                   help="objects simulated per action: the nearest to its path of each kind (default 4 4 6)")
    p.add_argument("--out", help="PNG picture of the seven simulated paths")
    p.add_argument("--engine", type=_engine, choices=("auto", "c", "mjx", "warp"), default="auto",
                   help="who steps the physics: C mj_step, MJX or MuJoCo Warp; auto (default): C, as [data] "
                        "engine")
    p.add_argument("--allow-overlap", action="store_true",
                   help="with --scene: simulate from a pose whose footprint overlaps an object or a wall")
    p.set_defaults(func=_command("label"))

    p = sub.add_parser("bench", help="benchmarks; JSON goes under results/bench/")
    p.add_argument("name", choices=BENCHMARKS)
    p.add_argument("--out-dir", default="results/bench", help="folder for the JSON result")
    p.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    p.add_argument("--tag", default=None, help="suffix of the JSON file name (default: cpu or gpu; scale: "
                                               "<platform>-<N>dev; online: the dataset's stem, then -<platform>)")
    p.add_argument("--batches", type=int, nargs="+", default=None,
                   help="physics: the batch sizes to time (default 256 4096 16384 on a GPU, 64 on a CPU); with "
                        "--engine c: the episodes of each world (default 560, --quick 28)")
    p.add_argument("--engine", "--impl", dest="engine", nargs="+", type=_engine, choices=("mjx", "warp", "c"),
                   default=None, help="physics: the MJX engines timed side by side on the same episodes "
                                      "(default mjx; warp needs warp-lang; --impl and 'jax' are older spellings); "
                                      "c: the CPU data engine, old and new, in both worlds (with mjx: MJX-JAX's "
                                      "labels of the same episodes too)")
    p.add_argument("--pool", type=int, nargs="+", default=None,
                   help="learn: the pool sizes n to time (time and peak memory per n, each in its own process)")
    p.add_argument("--max-gb", type=float, default=16.0,
                   help="learn --pool: skip an n whose memory estimate exceeds this (GB)")
    for flag, what in (("--features", "features d of the synthetic data (default 300)"),
                       ("--n-select", "features m ReliefF keeps, as [learn] n_select (default 100)"),
                       ("--n-test", "test samples (default 1000)"), ("--actions", "actions (default 1)")):
        p.add_argument(flag, type=int, default=None, help=f"learn --pool: {what}")
    p.add_argument("--orderings", type=int, default=None,
                   help="learn --pool: orderings, as [learn] orderings (default 1); online: orderings (default 6, "
                        "--quick 2)")
    p.add_argument("--cold-only", action="store_true", help="learn --pool: one run each (compile included), no warm run")
    p.add_argument("--baseline", default=None,
                   help="learn --pool: the git revision whose solver runs beside today's, or a folder holding "
                        "its curiojax/ (default: the last with the n x n Gram; none: skip it); physics --engine c: "
                        "the revision (or folder) whose rollout engine runs beside today's (default: none)")
    p.add_argument("--dataset", metavar="FILE.npz",
                   help="online: the data, as `curiojax sweep --dataset` reads it (or --public)")
    p.add_argument("--public", metavar="NAME", help="online: scikit-learn's bundled breast_cancer or digits (digit >= "
                                                    "5), raw units, split 60/40 into pool and test (or --dataset)")
    p.add_argument("--n-bootstrap", type=int, default=None,
                   help="online: bootstrap samples of both cells (default 50; 25 with --public)")
    p.add_argument("--checkpoints", type=int, nargs="+", default=None, metavar="K",
                   help="online: interaction counts compared, in n_bootstrap..pool size (default 100 250 400; "
                        "50 100 200 with --public; clipped to the pool)")
    p.add_argument("--scaling", default=None, help=f"online: as [learn] scaling: {', '.join(SCALINGS)} "
                                                   "(default GridConfig's)")
    p.add_argument("--bias", default=None, help="online: the learner's bias, learner.SVMConfig.bias: free or "
                                                "regularised (default SVMConfig's)")
    p.set_defaults(func=_command("bench"))

    p = sub.add_parser("run", help="a sweep file end to end: data, sweep, report (keys: sweeps/README.md)")
    p.add_argument("config", help="sweep TOML file, e.g. sweeps/quick.toml")
    p.add_argument("--out", help="results folder (default: results/<config stem>)")
    p.add_argument("--cache", default="results/cache", help="dataset cache folder")
    p.set_defaults(func=_command("sweep", "run"))

    p = sub.add_parser("data", help="build (or find in the cache) the dataset of a sweep file's [data]")
    p.add_argument("config", help="sweep TOML file")
    p.add_argument("--cache", default="results/cache", help="dataset cache folder")
    p.set_defaults(func=_command("sweep", "data"))

    p = sub.add_parser("sweep", help="run a sweep file's [learn] grid; writes results.csv and curves.csv")
    p.add_argument("config", help="sweep TOML file")
    p.add_argument("--dataset", help="your own npz: X_train (n, d), y_train (n,) in {0, 1}, X_test, y_test; "
                   "[data] is then ignored")
    p.add_argument("--out", help="results folder (default: results/<config stem>)")
    p.add_argument("--cache", default="results/cache", help="dataset cache folder (without --dataset)")
    p.set_defaults(func=_command("sweep", "grid"))

    p = sub.add_parser("wander", help="the learned affordances drive the robot through a random cluttered room")
    p.add_argument("--steps", type=int, default=100, help="actions per run (default 100)")
    p.add_argument("--seed", type=int, default=0, help="rooms, poses, training order, scan noise, tie-breaks")
    p.add_argument("--classifiers", help="folder holding classifiers.npz (as written under OUT/classifiers/curious); "
                   "default: train them on --dataset or on a small built dataset")
    p.add_argument("--dataset", help="dataset npz to train on (a `curiojax data` file, or X_train/y_train/...)")
    p.add_argument("--train-poses", type=int, default=120, help="without --dataset: training poses of the small "
                   "dataset built and cached under --cache (default 120)")
    p.add_argument("--cache", default="results/cache", help="dataset cache folder")
    p.add_argument("--objects", type=int, default=100, help="object slots of each random room")
    p.add_argument("--room-size", type=float, default=3.0, help="side of each random room (m)")
    p.add_argument("--world", help="a sweep file whose [data] sets the rooms (objects or density, room_size), the "
                                   "start poses (wall_margin, turn_clearance) and the physics (masses); it "
                                   "replaces --objects and --room-size, and sizes the small training dataset")
    p.add_argument("--compare", action="store_true", help="curious, no-curiosity-400, always-forward and oracle "
                   "controllers over --rooms rooms: compare.md, compare.json, compare.png")
    p.add_argument("--rooms", type=int, default=4, help="with --compare: random rooms (default 4)")
    p.add_argument("--chunk", type=int, default=None, help="with --compare: rooms run at once (default all)")
    p.add_argument("--scaling", choices=SCALINGS, default=GridConfig.scaling,
                   help=f"feature scaling of the trained classifiers, as [learn] scaling (default {GridConfig.scaling})")
    p.add_argument("--slots", type=int, nargs=3, default=None, metavar=("BOXES", "SPHERES", "CYLINDERS"),
                   help="objects simulated per action (default 4 4 6); in dense clutter 8 8 12 leaves far fewer "
                        "actions that run into unsimulated objects (see curiojax.control)")
    p.add_argument("--engine", "--physics-impl", dest="engine", type=_engine, choices=("mjx", "warp"),
                   default="mjx", help="MJX engine of the executed (and the oracle's) episodes, as [data] engine; "
                                       "warp needs warp-lang (--physics-impl and 'jax' are older spellings)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_command("wander"))

    p = sub.add_parser("audit", help="the learnability ladder of a sweep file's dataset: audit.json, audit.md, "
                                     "a ladder figure per action")
    p.add_argument("config", help="sweep TOML file: its [data] (the dataset, the physics) and [learn] (the linear "
                                  "ceiling's n_select, neighbours, C, scaling)")
    p.add_argument("--dataset", help="a dataset npz (`curiojax data`; a plain X/y npz gives the learnt rungs only)")
    p.add_argument("--out", help="output folder (default: results/audit-<config stem>)")
    p.add_argument("--cache", default="results/cache", help="dataset cache folder (without --dataset)")
    p.add_argument("--repeat-poses", type=int, default=64, help="test poses re-simulated for repeatability (0: skip)")
    p.add_argument("--probe-steps", type=int, default=2000, help="AdamW steps of the MLP probe")
    p.set_defaults(func=_command("audit"))

    p = sub.add_parser("report", help="figures and report.md of a results folder")
    p.add_argument("dir", help="results folder written by `curiojax sweep` or `curiojax run`")
    p.add_argument("--metric", default="accuracy", choices=("accuracy", "balanced_accuracy", "auc"),
                   help="the score of the figures and median tables (the findings test every one)")
    p.set_defaults(func=_command("sweep", "make_report"))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.distributed:
        from curiojax.infra import shard
        given = dict(coordinator_address=args.coordinator, num_processes=args.num_processes,
                     process_id=args.process_id)
        shard.initialize_distributed(**{k: v for k, v in given.items() if v is not None})
    try:
        compile_cache.enable(args.compile_cache)
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"curiojax {args.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Finished parts are on disk (written atomically); the same command picks up from there.
        print(f"curiojax {args.command}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
