"""Imported only inside the body of :func:`engine._warm_worker.worker` (tests/engine/test_pool_warm.py):
records the process that imported it."""

import os

IMPORTED_IN = os.getpid()
