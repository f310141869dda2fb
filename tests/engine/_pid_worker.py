"""A worker for tests/engine/test_pool_start.py: the process that ran the case."""

import os

import pandas as pd


def pid(payload):
    return {"t": pd.DataFrame({"i": [payload], "pid": [os.getpid()]})}
