"""Benchmark of the batch engine (crest.pipeline._runner): per-case overhead, no-work rerun, --jobs speed-up.

Run:  python benchmarks/bench_engine.py [--cases 300] [--fits 8]   (prints markdown tables)

* Overhead: a trivial worker (a 100-row shapes table per case) run over N cases;
  overhead per case = (wall time of run_stage - time spent inside the worker) / N.
  It covers id checks, keys, the per-case atomic commit (Parquet + marker +
  rename), assembly of the combined table, failures and the manifest.
* No-work rerun: the same call again (manifest fast path) and after one case changed.
* Speed-up: the rod bench's CPU-bound step -- Fourier-series load estimation
  (crest.estimation.estimate_rod, 21 terms) of the bundled rod-200/rod-300 shapes
  (true shapes, every 8th point, 20 um noise with different seeds) -- serial vs jobs=2.
  Median of ``--repeat`` runs, each in a fresh output folder (so every case is computed).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from crest.pipeline._runner import QUIET, Case, digest_bytes, read_manifest, run_stage
from crest.schemas import SHAPES_COLUMNS

ROOT = Path(__file__).resolve().parents[1]


def trivial(payload):
    i, n = payload
    s = np.linspace(0.0, 200.0, n)
    return {"shapes": pd.DataFrame({"point": np.arange(n), "s_mm": s, "x_mm": np.sin(s * 1e-2 * i), "y_mm": 0.0, "z_mm": s})}


def overhead(n_cases: int, workdir: Path):
    cases = {f"case-{i:04d}": Case(digest_bytes(str(i)), (i, 100)) for i in range(n_cases)}
    out = workdir / "overhead"
    t = time.perf_counter()
    res = run_stage("bench", out, cases, trivial, tables={"shapes": SHAPES_COLUMNS}, verbosity=QUIET)
    wall = time.perf_counter() - t
    inside = sum(c["elapsed_s"] for c in read_manifest(out)["stages"]["bench"]["cases"].values())
    t = time.perf_counter()
    res2 = run_stage("bench", out, cases, trivial, tables={"shapes": SHAPES_COLUMNS}, verbosity=QUIET)
    rerun = time.perf_counter() - t
    assert not res2.computed
    cases["case-0007"] = Case(digest_bytes("changed"), (7000, 100))
    t = time.perf_counter()
    res3 = run_stage("bench", out, cases, trivial, tables={"shapes": SHAPES_COLUMNS}, verbosity=QUIET)
    one = time.perf_counter() - t
    assert res3.computed == ["case-0007"] and not res.failures
    return wall, inside, rerun, one


def fit_worker(payload):
    from crest.estimation import estimate_rod
    from crest.mechanics import Rod

    L, q, s = payload
    rod = Rod.circular(L=L, diameter=1.4e-3, E=207e9, G=79e9)
    fit = estimate_rod(rod, np.asarray(q), np.asarray(s), method="fourier", n_loads=1, fourier_terms=21)
    return {"fits": pd.DataFrame({"load": np.arange(len(fit.loads)), "magnitude_N": [ld.magnitude for ld in fit.loads], "s_mm": [ld.s * 1e3 for ld in fit.loads]})}


def rod_bench_cases(n_fits: int):
    shapes = []
    for name, L in (("rod-200", 0.2), ("rod-300", 0.3)):
        ts = pd.read_parquet(ROOT / "sample_data" / name / "true_shapes.parquet")
        for case, g in ts.groupby("case", sort=True):
            g = g.iloc[::8]
            shapes.append((f"{name}-{case}", L, g[["x_mm", "y_mm", "z_mm"]].to_numpy() * 1e-3, g["s_mm"].to_numpy() * 1e-3))
    cases = {}
    for i in range(n_fits):
        name, L, q, s = shapes[i % len(shapes)]
        qn = q + np.random.default_rng(i).normal(0.0, 2e-5, q.shape)
        cases[f"{name}-{i}"] = Case(digest_bytes(qn.tobytes()), (L, qn, s))
    return cases


def speedup(n_fits: int, repeat: int, workdir: Path):
    cases = rod_bench_cases(n_fits)
    fit_worker(next(iter(cases.values())).payload)  # compile/load the numba cache once in the parent (fork inherits it)
    times = {}
    outputs = {}
    for jobs in (1, 2):
        ts = []
        for r in range(repeat):
            out = workdir / f"fit-{jobs}-{r}"
            t = time.perf_counter()
            run_stage("fit", out, cases, fit_worker, tables={"fits": {"case": "string", "load": "int64", "magnitude_N": "float64", "s_mm": "float64"}}, jobs=jobs, verbosity=QUIET)
            ts.append(time.perf_counter() - t)
            outputs[jobs] = (out / "fits.parquet").read_bytes()
        times[jobs] = statistics.median(ts)
    return times, outputs[1] == outputs[2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--fits", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="crest-bench-engine-"))
    try:
        wall, inside, rerun, one = overhead(a.cases, workdir)
        times, same = speedup(a.fits, a.repeat, workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; Python {sys.version.split()[0]}; {time.strftime('%Y-%m-%d')}\n")
    print("| what | figure | target |")
    print("|---|---|---|")
    print(f"| engine overhead per case ({a.cases} cases, 100-row table each) | {(wall - inside) / a.cases * 1e3:.2f} ms | <= 5 ms |")
    print(f"| first run, {a.cases} cases (wall) | {wall:.3f} s | |")
    print(f"| rerun, nothing changed (no work) | {rerun * 1e3:.1f} ms | < 1 s |")
    print(f"| rerun, one case changed | {one * 1e3:.1f} ms | |")
    print(f"| rod bench, {a.fits} Fourier fits, serial | {times[1]:.2f} s | |")
    print(f"| rod bench, {a.fits} Fourier fits, --jobs 2 | {times[2]:.2f} s | |")
    print(f"| speed-up --jobs 2 | {times[1] / times[2]:.2f}x | >= 1.7x |")
    print(f"| fits.parquet serial == --jobs 2 (bytes) | {same} | True |")


if __name__ == "__main__":
    main()
