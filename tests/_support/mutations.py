"""Dataset mutations and a folder snapshot shared by the bad-input suites
(tests/engine/test_bad_input.py, tests/hostile/): each mutation is ``f(dataset folder)``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest


def edit(rel, old, new):
    def f(ds: Path):
        p = ds / rel
        text = p.read_text()
        assert old in text, (rel, old)
        p.write_text(text.replace(old, new, 1))

    return f


def write(rel, data):
    def f(ds: Path):
        p = ds / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data if isinstance(data, bytes) else data.encode())

    return f


def remove(rel):
    def f(ds: Path):
        p = ds / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    return f


def truncate(rel):
    def f(ds: Path):
        p = ds / rel
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])

    return f


def rename(rel, new):
    def f(ds: Path):
        (ds / rel).rename(ds / new)

    return f


def unreadable(rel):
    def f(ds: Path):
        if os.geteuid() == 0:
            pytest.skip("root reads files whatever their permissions")
        (ds / rel).chmod(0)

    return f


def both(*fs):
    def f(ds):
        for g in fs:
            g(ds)

    return f


def snapshot(ds: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(ds):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            rel = p.relative_to(ds).as_posix()
            out[rel] = p.read_bytes() if p.is_file() else "dir"
    return out
