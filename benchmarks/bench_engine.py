"""Benchmark of the batch engine (crest.engine): per-case overhead, no-work rerun, --jobs speed-up.

Run:  python benchmarks/bench_engine.py [--cases 300] [--work DIR] [--repeat 3] [--method dirac|fourier]   (prints markdown tables)

* Overhead: a trivial worker (a 100-row shapes table per case) run over N cases;
  overhead per case = (wall time of run_stage - time spent inside the worker) / N.
  It covers id checks, keys, the per-case atomic commit (Parquet + marker +
  rename), assembly of the combined table, failures and the manifest.
* No-work rerun: the same call again (manifest fast path) and after one case changed.
* Speed-up: ``crest estimate`` (the pool starts cold in every repeat and is reused for the
  second dataset, as ``crest run`` reuses it from segment to estimate) (``--method``, default dirac; K from cases.csv) on the rod
  bench -- the 24 cases of Tables 3.2/3.3 (crest.benches.rod), rendered by crest
  simulate and segmented once into ``--work`` -- serial vs ``jobs=2``.  Median of
  ``--repeat`` runs, each into a fresh DIR (so every case is computed).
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

from crest.engine import QUIET, Case, digest_bytes, read_manifest, run_stage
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


def rod_bench(work: Path) -> list:
    """The 24 cases of Tables 3.2/3.3 (crest.benches.rod): rendered and segmented once into ``work``."""
    from crest.benches.rod import write_bench
    from crest.pipeline.segment import segment
    from crest.pipeline.simulate import simulate

    out = []
    for L, spec in write_bench(work / "spec").items():
        ds = work / f"rod-{L}"
        if not (ds / "truth.csv").exists():  # rendered once, reused by later runs of this benchmark
            simulate(spec / "LOADS.csv", spec / "crest.toml", ds, seed=1, overwrite=True, log=lambda m: None)
        segment(ds, verbosity=QUIET)
        out.append(ds)
    return out


def speedup(work: Path, repeat: int, workdir: Path, method: str):
    """``crest estimate`` (the real stage, on the engine) over the rod bench: serial vs --jobs 2."""
    from crest.engine.executors.pool import _close_pools
    from crest.pipeline.estimate import estimate

    datasets = rod_bench(work)
    times, cpu, outputs, n = {}, {}, {}, 0
    for jobs in (1, 2):
        ts, cs = [], []
        for r in range(repeat):
            t_total, blobs, n = 0.0, [], 0
            c = os.times()
            for ds in datasets:
                out = workdir / f"{ds.name}-{jobs}-{r}"
                out.mkdir()
                shutil.copy2(ds / "crest-out" / "shapes.parquet", out / "shapes.parquet")  # newer than the images: not re-segmented
                t = time.perf_counter()
                res = estimate(ds, out, method=method, jobs=jobs, verbosity=QUIET)
                t_total += time.perf_counter() - t
                n += len(res.computed)
                blobs.append((out / "estimates.parquet").read_bytes())
            _close_pools()  # reap the (reused) pool workers so their CPU time is counted, and start cold next repeat
            c2 = os.times()
            ts.append(t_total)
            cs.append((c2.user + c2.system + c2.children_user + c2.children_system) - (c.user + c.system + c.children_user + c.children_system))
            outputs[jobs] = blobs
        times[jobs], cpu[jobs] = statistics.median(ts), statistics.median(cs)
    return n, times, cpu, outputs[1] == outputs[2]


def napper(payload):
    time.sleep(payload)
    return {"t": pd.DataFrame({"slept_s": [payload]})}


def concurrency(workdir: Path, n: int = 8, nap: float = 0.5):
    """--jobs 2 over cases that sleep (no CPU): the pool's own efficiency, whatever else loads the machine."""
    cases = {f"nap-{i}": Case(str(i), nap) for i in range(n)}
    out = {}
    for jobs in (1, 2):
        t = time.perf_counter()
        run_stage("nap", workdir / f"nap-{jobs}", cases, napper, tables={"t": None}, jobs=jobs, verbosity=QUIET)
        out[jobs] = time.perf_counter() - t
    return out


def burn(n: int) -> int:
    x = 0
    for i in range(n):
        x += i * i
    return x


def bare_pool_control(n: int = 10**7) -> float:
    """Control without crest: 2 pure-Python loops, serial vs a bare 2-process pool.

    Its speed-up is what this machine gives two CPU-bound processes right now; the
    engine's --jobs 2 speed-up cannot exceed it.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    t = time.perf_counter()
    burn(n), burn(n)
    serial = time.perf_counter() - t
    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")) as ex:
        ex.submit(burn, 1).result()  # workers started
        t = time.perf_counter()
        list(ex.map(burn, [n, n]))
        pool = time.perf_counter() - t
    return serial / pool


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
        n_fits, times, cpu, same = speedup(a.work, a.repeat, workdir, a.method)
        rerun_cmd, rerun_inproc, imports = crest_run_rerun(workdir, a.repeat)
        naps = concurrency(workdir)
        control = bare_pool_control()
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
    print(f"| rod bench ({n_fits} cases, {a.method} fits), serial: wall (CPU) | {times[1]:.2f} s ({cpu[1]:.2f} s) | |")
    print(f"| rod bench, --jobs 2: wall (CPU, all processes) | {times[2]:.2f} s ({cpu[2]:.2f} s) | |")
    print(f"| speed-up --jobs 2 | {times[1] / times[2]:.2f}x | >= 1.7x |")
    print(f"| estimates.parquet serial == --jobs 2 (bytes) | {same} | True |")
    print(f"| control, no crest: 2 pure-Python loops, serial / bare 2-process pool | {control:.2f}x | 2x on 2 free cores |")
    print(f"| pool efficiency: 8 cases sleeping 0.5 s, serial / --jobs 2 | {naps[1]:.2f} s / {naps[2]:.2f} s = {naps[1] / naps[2]:.2f}x | 2x ideal |")


if __name__ == "__main__":
    main()
