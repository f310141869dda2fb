"""The bundled sample datasets, copied for a test without anything a user run left in them.

A newcomer runs the README's main job (``crest run sample_data/rod-200``) before the tests, in
the same checkout: that leaves ``sample_data/rod-200/crest-out/``. Tests copy sample data with
:func:`copy_sample`, which leaves out ``crest-out`` (the default DIR) and crest's staging
folders, so no test depends on what was run in the checkout before it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SAMPLE_DATA = ROOT / "sample_data"

#: what a user's run leaves in a dataset folder (the default DIR and its staging siblings)
RUN_LEFTOVERS = ("crest-out", ".crest-out.*")


def copy_sample(src, dst, **kwargs) -> Path:
    """Copy a dataset folder (a name under sample_data/ or a path) to ``dst`` without run outputs."""
    src = Path(src)
    if not src.is_absolute() and not src.exists():
        src = SAMPLE_DATA / src
    ignore = shutil.ignore_patterns(*RUN_LEFTOVERS)
    shutil.copytree(src, dst, ignore=ignore, **kwargs)
    return Path(dst)
