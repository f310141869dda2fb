"""Fixtures of the engine tests."""

from __future__ import annotations

import pytest

from crest.engine.executors import pool


@pytest.fixture
def no_pool():
    """No kept --jobs pool before or after the test (a test that counts or starts workers)."""
    pool._close_pools()
    yield
    pool._close_pools()
