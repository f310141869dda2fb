"""Workers for the fault-injection tests (a module, so pool workers can unpickle them)."""

from __future__ import annotations

import os
import signal
import time

import pandas as pd

from crest.engine import Case, digest_bytes

TABLES = {"t": {"case": "string", "v": "float64"}}


def maybe_die(payload):
    """``(value, die)``: a worker that kills its own process when ``die`` (a SIGKILL: no cleanup)."""
    v, die = payload
    if die:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.01)
    return {"t": pd.DataFrame({"v": [float(v)]})}


def report_pid(payload):
    """Write this worker's pid to ``payload`` (a path), then sleep long."""
    path, sleep = payload
    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(sleep)
    return {"t": pd.DataFrame({"v": [0.0]})}


def cases(n, die=()):
    return {f"c{i:02d}": Case(digest_bytes(str(i), str(f"c{i:02d}" in die)), (i, f"c{i:02d}" in die)) for i in range(n)}
