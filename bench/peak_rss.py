"""Peak resident memory and wall time of curiojax commands, each in its own process, e.g. a full-scale
`data`, `audit` or `wander` against the 8 GB a 16 GB laptop can give one job (issue 30).

    python bench/peak_rss.py --json results/bench/peak-rss-paper-cpu.json -- \
        "data sweeps/paper.toml --cache DIR" "audit sweeps/paper.toml --dataset FILE --out DIR" ...

Each quoted command is a `curiojax` command line, run as `python -m curiojax.cli ...` in a child process
(the children's peak resident set, `ru_maxrss`, is the largest of them so far, so each runs in a fresh
helper process of its own). Writes the JSON with the device, and per command its exit code, wall seconds
and peak RSS (GiB).
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time

from curiojax.infra.io import device_info, write_text_atomic

# The helper: runs one command and prints its children's peak RSS, so that each figure is its own.
_HELPER = ("import resource, subprocess, sys; rc = subprocess.call(sys.argv[1:]); "
           "print(rc, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20)")


def measure(command: str) -> dict:
    argv = [sys.executable, "-c", "import sys; from curiojax.cli import main; sys.exit(main())"] + shlex.split(command)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _HELPER] + argv, stdout=subprocess.PIPE, text=True)
    *said, last = out.stdout.strip().splitlines()
    print("\n".join(said), flush=True)
    rc, rss = last.split()
    return dict(command=f"curiojax {command}", returncode=int(rc), wall_s=round(time.perf_counter() - t0, 1),
                peak_rss_gib=round(float(rss), 3))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("commands", nargs="+", help="curiojax command lines, each quoted")
    ap.add_argument("--json", required=True, help="write the figures here")
    args = ap.parse_args()
    rows = []
    for c in args.commands:
        rows.append(measure(c))
        print(json.dumps(rows[-1]), flush=True)
    write_text_atomic(args.json, json.dumps({"benchmark": "peak-rss", "device": device_info(), "runs": rows},
                                            indent=1) + "\n")
    return 0 if all(r["returncode"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
