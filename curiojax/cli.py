"""The `curiojax` command. Each subcommand parses its arguments, calls the functional API and writes
files; user errors print one line and exit with code 2, without a traceback."""
from __future__ import annotations

import argparse
import importlib
import sys

from curiojax.scene import ConfigError

BENCHMARKS = ("scan", "learn", "physics")


def _scan(args: argparse.Namespace) -> int:
    from curiojax import render
    return render.scan_command(args)


def _label(args: argparse.Namespace) -> int:
    from curiojax import physics
    return physics.label_command(args)


def _bench(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"curiojax.benchmarks.{args.name}")
    return module.main(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="curiojax", description=__doc__)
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
    p.set_defaults(func=_scan)

    p = sub.add_parser("label", help="traversability labels of the seven actions, simulated with MJX")
    p.add_argument("--scene", help="JSON scene file (see README); prints the labels as JSON on stdout")
    p.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "YAW"), help="robot pose: m, m, rad")
    p.add_argument("--seed", type=int, default=0, help="random room and pose (ignored with --scene)")
    p.add_argument("--k", type=int, default=8, help="objects simulated per action (nearest the path)")
    p.add_argument("--out", help="PNG picture of the seven simulated paths")
    p.set_defaults(func=_label)

    p = sub.add_parser("bench", help="benchmarks; JSON goes under results/bench/")
    p.add_argument("name", choices=BENCHMARKS)
    p.add_argument("--out-dir", default="results/bench", help="folder for the JSON result")
    p.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    p.add_argument("--tag", default=None, help="suffix of the JSON file name (default: the device kind)")
    p.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"curiojax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
