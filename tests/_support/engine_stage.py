"""A tiny deterministic stage for the engine tests (importable by worker processes).

Each case integrates a damped oscillator ``x'' + 2 zeta w x' + w^2 x = 0`` with
fixed-step RK4 in numpy (no BLAS, so bit-for-bit reproducible in any process)
and returns its trajectory and a summary row.  Payload ``(w, zeta, steps, sleep, fail)``.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from crest.engine import Case, CaseFailed, digest_bytes, run_stage

TABLES = {
    "traj": {"case": "string", "k": "int64", "t": "float64", "x": "float64"},
    "summary": {"case": "string", "x_end": "float64", "energy": "float64"},
}


def oscillator(payload):
    w, zeta, steps, sleep, fail = payload
    if fail:
        raise CaseFailed(f"bad parameter w = {w}")
    if sleep:
        time.sleep(sleep)
    h = 10.0 / steps
    y = np.array([1.0, 0.0])

    def f(y):
        return np.array([y[1], -2 * zeta * w * y[1] - w * w * y[0]])

    xs = np.empty(steps + 1)
    xs[0] = y[0]
    for k in range(steps):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs[k + 1] = y[0]
    traj = pd.DataFrame({"k": np.arange(steps + 1), "t": np.arange(steps + 1) * h, "x": xs})
    summary = pd.DataFrame({"x_end": [y[0]], "energy": [0.5 * (y[1] ** 2 + w * w * y[0] ** 2)]})
    return {"traj": traj, "summary": summary}


def make_cases(n, *, steps=200, sleep=0.0, fail=(), w0=1.0):
    cases = {}
    for i in range(n):
        cid = f"c{i:03d}"
        payload = (w0 + 0.1 * i, 0.05, steps, sleep, cid in fail)
        cases[cid] = Case(digest_bytes(repr(payload[:3]), str(cid in fail)), payload)
    return cases


def run(out, n=12, *, steps=200, sleep=0.0, fail=(), **kw):
    return run_stage("osc", out, make_cases(n, steps=steps, sleep=sleep, fail=fail), oscillator, tables=TABLES, settings={"steps": steps}, **kw)


if __name__ == "__main__":  # the kill test: python engine_stage.py OUT N SLEEP [JOBS] (case c004 fails, as in the tests)
    import sys

    out, n, sleep = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    jobs = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    res = run(out, n, sleep=sleep, jobs=jobs, fail=("c004",), verbosity=1)
    sys.exit(res.exit_code)
