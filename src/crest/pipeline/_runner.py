"""Moved to :mod:`crest.engine`; this name goes once nothing imports it."""

from __future__ import annotations

from ..engine import *  # noqa: F403
from ..engine import __all__  # noqa: F401
from ..engine._digest import _jsonable  # noqa: F401
from ..engine._progress import Reporter as _Reporter  # noqa: F401
from ..engine.executors.pool import WORKER_DIED, _close_pools  # noqa: F401
