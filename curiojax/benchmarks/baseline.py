"""A baseline revision's package beside today's: unpacked from git (or found in a folder) and run in a child
process that imports it, so that a benchmark measures both the same way in one run."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def unpack(rev: str, into: str) -> Path | None:
    """The package at git revision `rev` under `into`, or `rev` itself when it is a folder holding a
    `curiojax/` package (a machine without the repository's history); None (and why on stderr) when
    neither works."""
    if (Path(rev) / "curiojax" / "__init__.py").is_file():
        return Path(rev).resolve()
    try:
        Path(into).mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "curiojax"], capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", into], input=archive, check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"baseline {rev}: not available ({' '.join(str(e).split())[:160]})", file=sys.stderr)
        return None
    return Path(into)


def child(script: str, tree: Path, fn: str, args: list[str], timeout_s: int, **env_vars: str) -> tuple[bool, dict | str]:
    """Runs `python script fn args...` in a fresh process that imports the package of `tree` (today's or a
    baseline's), with env_vars added to its environment; (True, the JSON of its last stdout line) or
    (False, its last stderr line)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(tree), os.environ.get("PYTHONPATH")])),
               **env_vars)
    run = subprocess.run([sys.executable, script, fn, *args], capture_output=True, text=True, timeout=timeout_s,
                         env=env, cwd=tree)
    if run.returncode == 0:
        return True, json.loads(run.stdout.strip().splitlines()[-1])
    return False, (run.stderr.strip().splitlines() or ["(no message)"])[-1][:200]
