"""Atomic writes (`curiojax.infra.io`): the file appears whole under its name, with the mode a plain open() gives
under the user's umask (not mkstemp's 0600), and no temporary file is left behind."""
import os
import stat

import numpy as np

from curiojax.infra.io import savez_atomic, write_text_atomic


def test_atomic_files_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        for mask in (0o022, 0o027, 0o077):
            os.umask(mask)
            text = write_text_atomic(tmp_path / f"t{mask:o}.txt", "x\n")
            arr = savez_atomic(tmp_path / f"a{mask:o}.npz", a=np.arange(3))
            plain = tmp_path / f"p{mask:o}"
            plain.write_text("x\n")                      # what open() gives, the reference
            for p in (text, arr):
                assert stat.S_IMODE(p.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o666 & ~mask
    finally:
        os.umask(old)
    assert (tmp_path / "t22.txt").read_text() == "x\n" and np.load(tmp_path / "a22.npz")["a"].tolist() == [0, 1, 2]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
