"""Workers for tests/engine/test_pool_warm.py: they import a module in their body, as the
real stages import crest.estimation inside ``estimate_shape``."""

from __future__ import annotations

import sys

import pandas as pd

LAZY = "engine._warm_lazy"


def worker(payload):
    """Which process imported the lazily imported module (a new ``fork`` pool: the parent)."""
    from engine import _warm_lazy

    return {"t": pd.DataFrame({"i": [payload], "imported_in": [_warm_lazy.IMPORTED_IN]})}


def was_warm(payload):
    """Whether the module was imported before this case ran (the initializer's doing under ``spawn``)."""
    warm = LAZY in sys.modules
    return {"t": pd.DataFrame({"i": [payload], "warm": [_lazy(warm)]})}


def _lazy(warm: bool) -> bool:
    import engine._warm_lazy  # noqa: F401 -- found through the call in was_warm

    return warm


def broken(payload):
    """Imports a module that does not exist: the warm-up skips it, each case reports it."""
    from engine import _no_such_module  # noqa: F401

    return {"t": pd.DataFrame({"i": [payload]})}
