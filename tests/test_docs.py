"""The code shown in README.md and docs/ runs as written, so that it cannot rot."""
from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _python_blocks():
    for path in DOCS:
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", path.read_text(), re.S)):
            yield pytest.param(block, id=f"{path.relative_to(ROOT)}[{i}]")


@pytest.mark.parametrize("code", list(_python_blocks()))
def test_python_block_runs(code):
    scope: dict = {}
    exec(compile(code, "<doc>", "exec"), scope)
    # the block's own comments give the shapes it prints; check them where it states one
    for line in code.splitlines():
        m = re.match(r"^(\w[\w.]*\.shape)\s+#\s*(\([\d, ]*\))", line)
        if m:
            assert str(tuple(eval(m.group(1), scope))) == m.group(2)


def test_the_front_page_stays_short_and_points_only_inside_the_repository():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 160
    import subprocess
    tracked = subprocess.run(["git", "ls-files", "*.md", "*.sh", "*.py", "*.toml"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.split()
    outside = [f for f in tracked if f != "tests/test_docs.py" and (ROOT / f).exists()
               and "../shared" in (ROOT / f).read_text()]
    assert outside == []
