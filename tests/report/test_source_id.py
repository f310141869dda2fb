"""The report's source line names the code exactly, without running git in the product."""

import shutil
import subprocess
from pathlib import Path

import pytest

from crest._source import _tree, source_tree_id

ROOT = Path(__file__).resolve().parents[2]


def _git(*args):
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)


def test_tree_id_is_gits_tree_hash(tmp_path):
    """On a folder git knows, the id equals `git write-tree`'s for it (committed or not)."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    d = tmp_path / "repo"
    (d / "pkg" / "sub").mkdir(parents=True)
    (d / "pkg" / "a.py").write_text("x = 1\n")
    (d / "pkg" / "sub" / "b.csv").write_bytes(b"a,b\n1,2\n")
    (d / "pkg" / "run.sh").write_text("#!/bin/sh\n")
    (d / "pkg" / "run.sh").chmod(0o755)
    (d / "pkg" / "__pycache__").mkdir()
    (d / "pkg" / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0junk")
    (d / "pkg" / "empty").mkdir()
    run = lambda *a: subprocess.run(["git", *a], cwd=d, capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    run("init", "-q")
    run("add", "pkg/a.py", "pkg/sub/b.csv", "pkg/run.sh")
    tree = run("write-tree")
    want = run("rev-parse", f"{tree}:pkg")
    assert _tree(d / "pkg").hex() == want


def test_installed_package_matches_the_checkout_when_clean():
    """In a clean checkout (CI's fresh clone), the installed package's id -- editable or
    copied into site-packages by `pip install .` -- is `git rev-parse HEAD:src/crest`."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    if _git("status", "--porcelain", "--untracked-files=all", "--", "src/crest").stdout.strip():
        pytest.skip("src/crest has uncommitted changes")
    assert source_tree_id() == _git("rev-parse", "HEAD:src/crest").stdout.strip()
