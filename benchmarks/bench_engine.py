"""Benchmark of the batch engine (crest.engine): per-case overhead, no-work rerun, --jobs speed-up.

Run:  python benchmarks/bench_engine.py [--cases 300] [--work DIR] [--repeat 3] [--method dirac|fourier]
      [--speedup-only] [--before SRC [--after SRC]]   (prints markdown tables)

Idle measurement of issue 17, item 4 (what the lead runs with nothing else on the machine):
  git worktree add --detach /tmp/wt-engine-before <the commit before the engine change>
  git worktree add --detach /tmp/wt-engine-after <the engine change>
  python benchmarks/bench_engine.py --speedup-only --repeat 5 --before /tmp/wt-engine-before/src --after /tmp/wt-engine-after/src
(``--before SRC``: the rod-bench rows for the crest at SRC and at ``--after`` (default: this
checkout), each repeat alternating the two, each in its own interpreters; two worktrees that
differ in the engine only also compare their estimates byte for byte.)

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
  (see the control rows), not the engine.  The *parent's share* (parent CPU over the CPU of
  all processes of the --jobs 2 run) bounds the speed-up whatever the load (Amdahl: at most
  1 / (share + (1 - share) / 2) on two cores, if the parent's work never overlapped the
  workers'; the workers' CPU in the same run tells what the fits cost in forked processes).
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


_WARM = """
import json, sys
from pathlib import Path
sys.path.insert(0, {bench!r})
from bench_engine import _estimate_all
datasets = [Path(p) for p in {datasets!r}]
_estimate_all(datasets, Path({out!r}, "warm-up"), 1, {method!r})
rows = []
for jobs in {order!r}:
    t, n, parent, workers, blobs = _estimate_all(datasets, Path({out!r}, f"in-{{jobs}}"), jobs, {method!r})
    Path({out!r}, f"estimates-{{jobs}}.bin").write_bytes(b"".join(blobs))
    rows.append([jobs, t, parent, workers])
print(json.dumps(rows))
"""


def _in_interpreter(code: str, src: str | None):
    """Run ``code`` in a fresh interpreter (``src``: the crest source folder it imports, else
    this checkout's); its last stdout line as JSON."""
    import json
    import subprocess

    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = os.pathsep.join([str(src), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def before_after(work: Path, repeat: int, workdir: Path, method: str, before: str, after: str | None = None):
    """The rod-bench rows for the crest at ``before`` and at ``after`` (this checkout), each repeat
    alternating the two (each in fresh interpreters: in-process = a warm parent in its own
    interpreter, cold = one interpreter per call): ``{(which, mode): (summary, outputs
    identical serial vs --jobs 2)}`` and whether the estimates equal between the two."""
    datasets = [str(d) for d in rod_bench(work)]
    bench = str(Path(__file__).resolve().parent)
    src = {"before": before, "after": after or str(ROOT / "src")}
    runs, outputs = {}, {}
    for which in src:  # untimed: numba's cache of each checkout filled (a new worktree compiles its kernels once)
        _in_interpreter(_COLD.format(bench=bench, datasets=datasets, out=str(workdir / f"{which}-compile"), jobs=1, method=method), src[which])
    for r in range(repeat):
        for which in (("before", "after") if r % 2 == 0 else ("after", "before")):
            order = (1, 2) if r % 2 == 0 else (2, 1)
            out = workdir / f"{which}-in-{r}"
            for row in _in_interpreter(_WARM.format(bench=bench, datasets=datasets, out=str(out), order=order, method=method), src[which]):
                runs.setdefault((which, "in-process"), []).append(tuple(row))
            for jobs in order:
                outputs.setdefault((which, "in-process", jobs), (out / f"estimates-{jobs}.bin").read_bytes())
                cold = workdir / f"{which}-cold-{jobs}-{r}"
                t, _, parent, workers = _in_interpreter(_COLD.format(bench=bench, datasets=datasets, out=str(cold), jobs=jobs, method=method), src[which])
                runs.setdefault((which, "cold process"), []).append((jobs, t, parent, workers))
                outputs.setdefault((which, "cold process", jobs), (cold / "estimates.bin").read_bytes())
    figs = {k: (_summary(v), outputs[(*k, 1)] == outputs[(*k, 2)]) for k, v in runs.items()}
    return figs, all(outputs[("before", m, j)] == outputs[("after", m, j)] for m in ("in-process", "cold process") for j in (1, 2))


def _alternating(repeat: int):
    """(repeat, jobs) in the order 1, 2, 2, 1, 1, 2, ...: drifts of the machine's load hit both."""
    for r in range(repeat):
        for jobs in ((1, 2) if r % 2 == 0 else (2, 1)):
            yield r, jobs


def _summary(runs):
    """{jobs: (median wall, median CPU of all processes, (low, high) CPU critical path,
    (median parent CPU, median workers' CPU, median parent share))} of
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
        share = [p / (p + sum(ws)) for _, _, p, ws in rows]
        split = (statistics.median(p for _, _, p, _ in rows), statistics.median(sum(ws) for _, _, _, ws in rows), statistics.median(share))
        out[jobs] = (statistics.median(walls), statistics.median(cpus), (statistics.median(low), statistics.median(high)), split)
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


IDLE_COMMAND = "python benchmarks/bench_engine.py --speedup-only --repeat 5 --before /tmp/wt-engine-before/src --after /tmp/wt-engine-after/src"


def _speedup_rows(label: str, n_fits: int, method: str, fig: dict, same: bool) -> None:
    print(f"| rod bench ({n_fits} cases, {method} fits), {label}: serial wall (CPU) | {fig[1][0]:.2f} s ({fig[1][1]:.2f} s) | |")
    lo, hi = fig[2][2]
    print(f"| same, --jobs 2: wall (CPU, all processes; its critical path on 2 idle cores) | {fig[2][0]:.2f} s ({fig[2][1]:.2f} s; {lo:.2f}-{hi:.2f} s) | |")
    parent, workers, share = fig[2][3]
    amdahl = 1.0 / (share + (1.0 - share) / 2.0)
    print(f"| same, --jobs 2: parent CPU / workers' CPU / parent's share (Amdahl bound on 2 cores) | {parent:.2f} s / {workers:.2f} s / {share:.1%} ({amdahl:.2f}x) | |")
    print(f"| speed-up --jobs 2, {label}: wall / CPU-normalized | {fig[1][0] / fig[2][0]:.2f}x / {fig[1][1] / hi:.2f}-{fig[1][1] / lo:.2f}x | >= 1.7x |")
    print(f"| estimates.parquet serial == --jobs 2 (bytes), {label} | {same} | True |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "crest-bench-engine-work", help="cache of the rendered rod bench")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="dirac", choices=("dirac", "fourier", "gaussian"), help="load parameterization of the rod-bench fits")
    ap.add_argument("--speedup-only", action="store_true", help="only the rod-bench --jobs 2 rows and the bare-process control")
    ap.add_argument("--before", metavar="SRC", help="the rod-bench rows of the crest source folder SRC (a worktree's src) and of --after, alternated")
    ap.add_argument("--after", metavar="SRC", help="with --before: the crest source folder to compare with it (default: this checkout's src)")
    a = ap.parse_args()
    load0 = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    if load0[0] > 0.5:
        print(f"warning: load average {load0[0]:.1f} at the start: wall-clock speed-ups measure the CPU share this session gets, not the engine; read the CPU and parent-share rows\n", file=sys.stderr)
    workdir = Path(tempfile.mkdtemp(prefix="crest-bench-engine-"))
    try:
        if not a.speedup_only:
            wall, inside, rerun, one = overhead(a.cases, workdir)
        control0 = bare_pool_control()
        if a.before:
            compared, same_both = before_after(a.work, a.repeat, workdir, a.method, a.before, a.after)
            n_fits = 24
        else:
            n_fits, warm, same, loads = speedup(a.work, a.repeat, workdir, a.method)
            cold, same_cold = speedup_cold(a.work, a.repeat, workdir, a.method)
        if not a.speedup_only:
            small = small_batch(workdir)
            rerun_cmd, rerun_inproc, imports = crest_run_rerun(workdir, a.repeat)
            naps = concurrency(workdir)
        control = bare_pool_control()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    print(f"Machine: {_cpu_model()}, {os.cpu_count()} CPUs; Python {sys.version.split()[0]}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC; load average {' '.join(f'{x:.1f}' for x in load0)} at the start, {load} at the end; other work on the machine slows --jobs most\n")
    print("| what | figure | target |")
    print("|---|---|---|")
    if not a.speedup_only:
        print(f"| engine overhead per case ({a.cases} cases, 100-row table each) | {(wall - inside) / a.cases * 1e3:.2f} ms | <= 5 ms |")
        print(f"| first run, {a.cases} cases (wall) | {wall:.3f} s | |")
        print(f"| rerun, nothing changed (no work) | {rerun * 1e3:.1f} ms | < 1 s |")
        print(f"| rerun, one case changed | {one * 1e3:.1f} ms | |")
        print(f"| second `crest run` on rod-200, nothing changed: in-process | {rerun_inproc * 1e3:.0f} ms | < 1 s |")
        print(f"| same, whole command (`python -c 'import crest.cli'` alone: {imports:.2f} s) | {rerun_cmd:.2f} s | |")
    if a.before:
        for which in ("before", "after"):
            for mode, label in (("in-process", "in-process (warm parent, cold pool)"), ("cold process", "cold process (a user's `crest estimate` call)")):
                fig, ok = compared[(which, mode)]
                _speedup_rows(f"{which}, {label}", n_fits, a.method, fig, ok)
        print(f"| estimates.parquet before == after (bytes, serial and --jobs 2; True expected only when the two differ in the engine alone) | {same_both} | True |")
    else:
        print(f"| (load average during the in-process repeats) | {' '.join(f'{x:.1f}' for x in loads)} | |")
        for label, fig, ok in (("in-process (warm parent, cold pool)", warm, same), ("cold process (a user's `crest estimate` call)", cold, same_cold)):
            _speedup_rows(label, n_fits, a.method, fig, ok)
    if not a.speedup_only:
        print(f"| one trivial case: serial / --jobs 2 (cold pool) | {small[0] * 1e3:.0f} ms / {small[1] * 1e3:.0f} ms | |")
        print(f"| pool efficiency: 8 cases sleeping 0.5 s, serial / --jobs 2 | {naps[1]:.2f} s / {naps[2]:.2f} s = {naps[1] / naps[2]:.2f}x | 2x ideal |")
    print(f"| control, no crest: 2 pure-Python loops, serial / bare 2-process pool, before / after the rows | {control0:.2f}x / {control:.2f}x | 2x on 2 free cores |")
    print("\nIdle measurement (nothing else running: `uptime` load < 0.3, the control row near 2x), after "
          "`git worktree add --detach /tmp/wt-engine-before <commit before the engine change>` and "
          f"`git worktree add --detach /tmp/wt-engine-after <the engine change>`: `{IDLE_COMMAND}`")


if __name__ == "__main__":
    main()
