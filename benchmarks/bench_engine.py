"""Benchmark of the batch engine (crest.engine): per-case overhead, no-work rerun, --jobs speed-up.

Run:  python benchmarks/bench_engine.py [--cases 300] [--work DIR] [--repeat 3] [--method dirac|fourier]   (prints markdown tables)

* Overhead: a trivial worker (a 100-row shapes table per case) run over N cases;
  overhead per case = (wall time of run_stage - time spent inside the worker) / N.
  It covers id checks, keys, the per-case atomic commit (Parquet + marker +
  rename), assembly of the combined table, failures and the manifest.
* No-work rerun: the same call again (manifest fast path) and after one case changed.
* Speed-up: ``crest estimate`` (``--method``, default dirac; K from cases.csv) on the rod
  bench -- the 24 cases of Tables 3.2/3.3 (crest.benches.rod), rendered by crest simulate and
  segmented once into ``--work`` -- serial vs ``jobs=2``, two ways:

  - *in-process*: in this process, after one untimed serial pass (so this parent has the
    estimator imported and numba's kernels loaded, as a second stage of ``crest run`` would);
    the pool starts cold in every repeat (new worker processes, forked from this parent) and is
    reused for the second dataset, as ``crest run`` reuses it from segment to estimate.
  - *cold process*: each repeat a fresh interpreter (``import crest.pipeline.estimate``, then
    the two estimate calls timed), as a user's ``crest estimate --jobs 2`` meets it: the
    parent and its workers load numba's cache themselves.

  Serial and ``--jobs 2`` repeats alternate (1, 2, 2, 1, ...), so a change in the machine's
  load hits both; medians of ``--repeat``, each into a fresh DIR (every case computed).  CPU
  is counted per process (Linux /proc), and the *CPU-normalized* speed-up is serial CPU over
  the --jobs run's critical path at the CPU each process used, between max(busiest worker,
  all processes / 2) (the parent's reading, planning and commits overlapping the workers) and
  parent + busiest worker (none overlapping): the speed-up two idle cores would give.  On a
  machine shared with other work the wall speed-up measures the share the scheduler gives
  (see the control rows), not the engine.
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


def _cpu_of(pid: int) -> float:
    """CPU seconds (user + system) of a live process, from /proc (Linux; nan elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _own_cpu() -> float:
    t = os.times()
    return t.user + t.system


def _estimate_all(datasets, outdir: Path, jobs: int, method: str):
    """``crest estimate`` over ``datasets`` into fresh folders under ``outdir``: (wall s, cases,
    parent CPU s, [CPU s of each pool worker], estimates.parquet bytes of each)."""
    from crest.engine.executors import pool
    from crest.pipeline.estimate import estimate

    t_total, c0, blobs, n, workers = 0.0, _own_cpu(), [], 0, {}
    for ds in datasets:
        out = outdir / ds.name
        out.mkdir(parents=True)
        shutil.copy2(ds / "crest-out" / "shapes.parquet", out / "shapes.parquet")  # newer than the images: not re-segmented
        t = time.perf_counter()
        res = estimate(ds, out, method=method, jobs=jobs, verbosity=QUIET)
        t_total += time.perf_counter() - t
        n += len(res.computed)
        blobs.append((out / "estimates.parquet").read_bytes())
        for ex in pool._POOL.values():
            for pid in list(getattr(ex, "_processes", None) or {}):
                workers[pid] = _cpu_of(pid)
    parent = _own_cpu() - c0
    pool._close_pools()  # start cold next repeat
    return t_total, n, parent, list(workers.values()), blobs


_COLD = """
import json, sys
from pathlib import Path
sys.path.insert(0, {bench!r})
import crest.pipeline.estimate  # imported before the timing, as for the in-process figure
from bench_engine import _estimate_all
t, n, parent, workers, blobs = _estimate_all([Path(p) for p in {datasets!r}], Path({out!r}), {jobs}, {method!r})
Path({out!r}, "estimates.bin").write_bytes(b"".join(blobs))
print(json.dumps([t, n, parent, workers]))
"""


def _alternating(repeat: int):
    """(repeat, jobs) in the order 1, 2, 2, 1, 1, 2, ...: drifts of the machine's load hit both."""
    for r in range(repeat):
        for jobs in ((1, 2) if r % 2 == 0 else (2, 1)):
            yield r, jobs


def _summary(runs):
    """{jobs: (median wall, median CPU of all processes, (low, high) CPU critical path)} of
    [(jobs, wall, parent CPU, [worker CPU])].  The critical path is what two idle cores would
    take at that CPU: at least max(busiest worker, all / 2) (the parent's work overlapping the
    workers'), at most parent + busiest worker (none of it overlapping)."""
    out = {}
    for jobs in (1, 2):
        rows = [x for x in runs if x[0] == jobs]
        walls = [w for _, w, _, _ in rows]
        cpus = [p + sum(ws) for _, _, p, ws in rows]
        low = [max(max(ws), (p + sum(ws)) / 2) if ws else p for _, _, p, ws in rows]
        high = [p + max(ws, default=0.0) for _, _, p, ws in rows]
        out[jobs] = (statistics.median(walls), statistics.median(cpus), (statistics.median(low), statistics.median(high)))
    return out


def speedup(work: Path, repeat: int, workdir: Path, method: str):
    """``crest estimate`` (the real stage, on the engine) over the rod bench, serial vs --jobs 2,
    in this process (warm parent, cold pool per repeat): (cases, {jobs: (wall, CPU, CPU-critical)},
    outputs identical, loads seen)."""
    datasets = rod_bench(work)
    _estimate_all(datasets, workdir / "warm-up", 1, method)  # untimed: imports and numba's kernels in this parent
    runs, outputs, n, loads = [], {}, 0, []
    for r, jobs in _alternating(repeat):
        loads.append(os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"))
        t, n, parent, workers, blobs = _estimate_all(datasets, workdir / f"in-{jobs}-{r}", jobs, method)
        runs.append((jobs, t, parent, workers))
        outputs.setdefault(jobs, blobs)
    return n, _summary(runs), outputs[1] == outputs[2], loads


def speedup_cold(work: Path, repeat: int, workdir: Path, method: str):
    """The same in a fresh interpreter per repeat (cold parent, cold pool): as a user's
    ``crest estimate --jobs 2`` call meets it."""
    import json
    import subprocess

    datasets = [str(d) for d in rod_bench(work)]
    runs, outputs = [], {}
    for r, jobs in _alternating(repeat):
        out = workdir / f"cold-{jobs}-{r}"
        code = _COLD.format(bench=str(Path(__file__).resolve().parent), datasets=datasets, out=str(out), jobs=jobs, method=method)
        proc = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
        t, _, parent, workers = json.loads(proc.stdout.strip().splitlines()[-1])
        runs.append((jobs, t, parent, workers))
        outputs.setdefault(jobs, (out / "estimates.bin").read_bytes())
    return _summary(runs), outputs[1] == outputs[2]


def small_batch(workdir: Path, repeat: int = 5):
    """One trivial case, serial vs --jobs 2 from a cold pool (in this warm process): what a
    pool costs a batch too small to gain from it."""
    from crest.engine.executors.pool import _close_pools

    ts = {1: [], 2: []}
    for r, jobs in _alternating(repeat):
        _close_pools()
        cases = {"only": Case(digest_bytes(str(r)), (r, 100))}
        t = time.perf_counter()
        run_stage("small", workdir / f"small-{jobs}-{r}", cases, trivial, tables={"shapes": SHAPES_COLUMNS}, jobs=jobs, verbosity=QUIET)
        ts[jobs].append(time.perf_counter() - t)
    _close_pools()
    return statistics.median(ts[1]), statistics.median(ts[2])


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


def _cpu_model() -> str:
    """``lscpu``'s Model name (from /proc/cpuinfo), else the platform's processor name."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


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
        n_fits, warm, same, loads = speedup(a.work, a.repeat, workdir, a.method)
        cold, same_cold = speedup_cold(a.work, a.repeat, workdir, a.method)
        small = small_batch(workdir)
        rerun_cmd, rerun_inproc, imports = crest_run_rerun(workdir, a.repeat)
        naps = concurrency(workdir)
        control = bare_pool_control()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    print(f"Machine: {_cpu_model()}, {os.cpu_count()} CPUs; Python {sys.version.split()[0]}; {time.strftime('%Y-%m-%d %H:%M')}; load average {load} (during the in-process speed-up repeats: {' '.join(f'{x:.1f}' for x in loads)}; other work on the machine slows --jobs most)\n")
    print("| what | figure | target |")
    print("|---|---|---|")
    print(f"| engine overhead per case ({a.cases} cases, 100-row table each) | {(wall - inside) / a.cases * 1e3:.2f} ms | <= 5 ms |")
    print(f"| first run, {a.cases} cases (wall) | {wall:.3f} s | |")
    print(f"| rerun, nothing changed (no work) | {rerun * 1e3:.1f} ms | < 1 s |")
    print(f"| rerun, one case changed | {one * 1e3:.1f} ms | |")
    print(f"| second `crest run` on rod-200, nothing changed: in-process | {rerun_inproc * 1e3:.0f} ms | < 1 s |")
    print(f"| same, whole command (`python -c 'import crest.cli'` alone: {imports:.2f} s) | {rerun_cmd:.2f} s | |")
    for label, fig, ok in (("in-process (warm parent, cold pool)", warm, same), ("cold process (a user's `crest estimate` call)", cold, same_cold)):
        print(f"| rod bench ({n_fits} cases, {a.method} fits), {label}: serial wall (CPU) | {fig[1][0]:.2f} s ({fig[1][1]:.2f} s) | |")
        lo, hi = fig[2][2]
        print(f"| same, --jobs 2: wall (CPU, all processes; its critical path on 2 idle cores) | {fig[2][0]:.2f} s ({fig[2][1]:.2f} s; {lo:.2f}-{hi:.2f} s) | |")
        print(f"| speed-up --jobs 2, {label}: wall / CPU-normalized | {fig[1][0] / fig[2][0]:.2f}x / {fig[1][1] / hi:.2f}-{fig[1][1] / lo:.2f}x | >= 1.7x |")
        print(f"| estimates.parquet serial == --jobs 2 (bytes), {label} | {ok} | True |")
    print(f"| one trivial case: serial / --jobs 2 (cold pool) | {small[0] * 1e3:.0f} ms / {small[1] * 1e3:.0f} ms | |")
    print(f"| control, no crest: 2 pure-Python loops, serial / bare 2-process pool | {control:.2f}x | 2x on 2 free cores |")
    print(f"| pool efficiency: 8 cases sleeping 0.5 s, serial / --jobs 2 | {naps[1]:.2f} s / {naps[2]:.2f} s = {naps[1] / naps[2]:.2f}x | 2x ideal |")


if __name__ == "__main__":
    main()
