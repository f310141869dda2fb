"""Workers for tests/engine/test_pool_start.py (the process that ran the case) and test_pack.py."""

import os

import pandas as pd


def pid(payload):
    return {"t": pd.DataFrame({"i": [payload], "pid": [os.getpid()]})}


def rows(payload):
    """Typed rows of every contract type (tests/engine/test_pack.py)."""
    i = int(payload)
    return {"t": pd.DataFrame({"x": [0.1 * i, float("nan")], "n": [i, i + 1], "ok": [True, False], "label": [f"c{i}", None]})}


def undeclared(payload):
    return {"other": pd.DataFrame({"i": [payload]})}


def not_a_frame(payload):
    return {"t": [payload]}


def cases(n: int) -> dict:
    """``n`` cases ``c0 .. c<n-1>`` whose payload is their number."""
    from crest.engine import Case

    return {f"c{i}": Case(str(i), i) for i in range(n)}
