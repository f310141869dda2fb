"""Benchmarks of crest report / crest reproduce (run: python benchmarks/bench_report.py [--full]).

Prints a markdown table of median wall times on this machine:

* ``crest report`` over sample_data/rod-200 (3 cases, estimated once beforehand);
* the mechanics part of ``crest reproduce`` (Figs. 3.2, 3.3, 3.5/3.6);
* with ``--full``: the whole ``crest reproduce`` (every bench, 2 workers), once.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), repeat


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="also time the whole crest reproduce (minutes)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from crest.pipeline.report import report
    from crest.benches.reproduce import reproduce
    from crest.pipeline.run import run

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(tmp) / "rod-200"
        shutil.copytree(ROOT / "sample_data" / "rod-200", ds)
        run(ds, None, upto="report", method="dirac", echo=lambda m: None)
        t, n = median_time(lambda: report(ds), args.repeat)
        rows.append(("crest report, sample_data/rod-200 (3 cases, 3 figures)", t, n))
        reproduce(Path(tmp) / "warm", only=("mechanics",), jobs=1, command="bench")  # numba cache warm
        t, n = median_time(lambda: reproduce(Path(tmp) / "mech", only=("mechanics",), jobs=1, command="bench"), args.repeat)
        rows.append(("crest reproduce --only mechanics", t, n))
        if args.full:
            t, n = median_time(lambda: reproduce(Path(tmp) / "full", jobs=2, command="bench", log=lambda m: None), 1)
            rows.append(("crest reproduce (all parts, --jobs 2)", t, n))
    print("| benchmark | median wall time | runs |")
    print("|---|---:|---:|")
    for name, t, n in rows:
        print(f"| {name} | {t:.2f} s | {n} |")


if __name__ == "__main__":
    main()
