"""Benchmark of the batch engine (crest.pipeline._runner): per-case overhead, no-work rerun, --jobs speed-up.

Run:  python benchmarks/bench_engine.py [--cases 300] [--work DIR] [--repeat 3] [--method dirac|fourier]   (prints markdown tables)

* Overhead: a trivial worker (a 100-row shapes table per case) run over N cases;
  overhead per case = (wall time of run_stage - time spent inside the worker) / N.
  It covers id checks, keys, the per-case atomic commit (Parquet + marker +
  rename), assembly of the combined table, failures and the manifest.
* No-work rerun: the same call again (manifest fast path) and after one case changed.
* Speed-up: the rod bench's CPU-bound stage -- the 24 cases of Tables 3.2/3.3
  (crest.pipeline.bench, rendered by crest simulate and segmented once into ``--work``),
  each fitted as crest estimate does (``--method``, default dirac; K from cases.csv) -- serial vs jobs=2.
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
    """One rod-bench case, as crest estimate fits it (dirac, K from cases.csv)."""
    from crest.estimation import estimate_rod
    from crest.pipeline.estimate import ESTIMATES_COLUMNS, fit_rows

    rod, case, q, s, K, method = payload
    fit = estimate_rod(rod, q, s, method=method, n_loads=K)
    rows, _fits, _dist = fit_rows(case, fit, rod.L)
    return {"estimates": pd.DataFrame(rows, columns=list(ESTIMATES_COLUMNS))}


def rod_bench_cases(work: Path, method: str = "dirac"):
    """The 24 cases of Tables 3.2/3.3 (crest.pipeline.bench), rendered, segmented: {case: Case}."""
    from crest.pipeline.bench import write_bench
    from crest.pipeline.estimate import read_shapes
    from crest.pipeline.segment import segment
    from crest.pipeline.simulate import simulate
    from crest.schemas import load_config

    cases = {}
    for L, spec in write_bench(work / "spec").items():
        ds = work / f"rod-{L}"
        if not (ds / "truth.csv").exists():  # rendered once, reused by later runs of this benchmark
            simulate(spec / "LOADS.csv", spec / "crest.toml", ds, seed=1, overwrite=True, log=lambda m: None)
        segment(ds, verbosity=QUIET)
        rod = load_config(ds / "crest.toml").rod.rod()
        n_loads = dict(pd.read_csv(ds / "cases.csv")[["case", "n_loads"]].itertuples(index=False))
        for case, (q, s) in read_shapes(ds / "crest-out" / "shapes.parquet").items():
            cases[f"{L}-{case}"] = Case(digest_bytes(q.tobytes(), s.tobytes()), (rod, case, q, s, int(n_loads[case]), method))
    return cases


def speedup(work: Path, repeat: int, workdir: Path, method: str):
    from crest.pipeline.estimate import ESTIMATES_COLUMNS

    cases = rod_bench_cases(work, method)
    fit_worker(next(iter(cases.values())).payload)  # numba compiled / cache loaded once in the parent (fork inherits it)
    times, outputs = {}, {}
    for jobs in (1, 2):
        ts = []
        for r in range(repeat):
            out = workdir / f"fit-{jobs}-{r}"
            t = time.perf_counter()
            run_stage("estimate", out, cases, fit_worker, tables={"estimates": ESTIMATES_COLUMNS}, jobs=jobs, verbosity=QUIET)
            ts.append(time.perf_counter() - t)
            outputs[jobs] = (out / "estimates.parquet").read_bytes()
        times[jobs] = statistics.median(ts)
    return len(cases), times, outputs[1] == outputs[2]


def crest_run_rerun(workdir: Path, repeat: int):
    """Wall time of a second ``crest run`` on rod-200 (nothing changed), as a whole command and in-process."""
    import subprocess

    from crest.pipeline.run import run

    ds = workdir / "rod-200"
    shutil.copytree(ROOT / "sample_data" / "rod-200", ds)
    crest = [sys.executable, "-c", "from crest.cli import main; main()", "run", str(ds), "-q"]
    subprocess.run(crest, check=True, capture_output=True)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(crest, check=True, capture_output=True)
        ts.append(time.perf_counter() - t)
    t = time.perf_counter()
    runs = run(ds, echo=lambda m: None)
    inproc = time.perf_counter() - t
    assert all(r.computed == 0 for r in runs)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import crest.cli"], check=True)
    imports = time.perf_counter() - t
    return statistics.median(ts), inproc, imports


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "crest-bench-engine-work", help="cache of the rendered rod bench")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="dirac", choices=("dirac", "fourier", "gaussian"), help="load parameterization of the rod-bench fits")
    a = ap.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="crest-bench-engine-"))
    try:
        wall, inside, rerun, one = overhead(a.cases, workdir)
        n_fits, times, same = speedup(a.work, a.repeat, workdir, a.method)
        rerun_cmd, rerun_inproc, imports = crest_run_rerun(workdir, a.repeat)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; Python {sys.version.split()[0]}; {time.strftime('%Y-%m-%d %H:%M')}; load average {load} (other work on the machine slows --jobs most)\n")
    print("| what | figure | target |")
    print("|---|---|---|")
    print(f"| engine overhead per case ({a.cases} cases, 100-row table each) | {(wall - inside) / a.cases * 1e3:.2f} ms | <= 5 ms |")
    print(f"| first run, {a.cases} cases (wall) | {wall:.3f} s | |")
    print(f"| rerun, nothing changed (no work) | {rerun * 1e3:.1f} ms | < 1 s |")
    print(f"| rerun, one case changed | {one * 1e3:.1f} ms | |")
    print(f"| second `crest run` on rod-200, nothing changed: in-process | {rerun_inproc * 1e3:.0f} ms | < 1 s |")
    print(f"| same, whole command (`python -c 'import crest.cli'` alone: {imports:.2f} s) | {rerun_cmd:.2f} s | |")
    print(f"| rod bench ({n_fits} cases, {a.method} fits), serial | {times[1]:.2f} s | |")
    print(f"| rod bench, --jobs 2 | {times[2]:.2f} s | |")
    print(f"| speed-up --jobs 2 | {times[1] / times[2]:.2f}x | >= 1.7x |")
    print(f"| estimates.parquet serial == --jobs 2 (bytes) | {same} | True |")


if __name__ == "__main__":
    main()
