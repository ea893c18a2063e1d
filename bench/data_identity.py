"""Whether two dataset files hold the same data, array by array and byte for byte (NaN included), e.g. one
built at another batch or by an earlier revision: the proof that `[data] batch` leaves a dataset as it is.

    python bench/data_identity.py A.npz B.npz [--json results/bench/data-batch-identity-cpu.json]

Compared: every array but the provenance (`config_json`, `config_hash`, `versions_json`, `device`), whose
differences are listed. Exit 0 when the data are identical, 1 otherwise.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

PROVENANCE = ("config_json", "config_hash", "versions_json", "device")


def compare(a_path: str, b_path: str) -> dict:
    a, b = np.load(a_path, allow_pickle=False), np.load(b_path, allow_pickle=False)
    data = sorted(set(a.files) - set(PROVENANCE))
    differ = [k for k in data if k not in b.files or a[k].dtype != b[k].dtype or a[k].shape != b[k].shape
              or a[k].tobytes() != b[k].tobytes()]
    digest = hashlib.sha256(b"".join(a[k].tobytes() for k in data)).hexdigest()
    text = lambda f, k: str(f[k]) if k in f.files else None   # noqa: E731
    provenance = {k: [text(a, k), text(b, k)] for k in PROVENANCE if text(a, k) != text(b, k)}
    return {"a": str(a_path), "b": str(b_path), "arrays": len(data),
            "missing_in_b": sorted(set(data) - set(b.files)), "extra_in_b": sorted(set(b.files) - set(a.files)),
            "differ": differ, "identical": not differ and set(a.files) == set(b.files),
            "data_sha256": digest, "provenance_differs": provenance}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--json", help="write the comparison here")
    args = ap.parse_args()
    out = compare(args.a, args.b)
    print(json.dumps({k: v for k, v in out.items() if k != "provenance_differs"}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if out["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
