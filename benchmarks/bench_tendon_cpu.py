"""CPU time of the tendon estimator (issue 17): per-case ``estimate_case`` on the virtual bench of
Tables 4.2-4.4 and tracking-mode frames/s, by ``time.process_time`` (the machine is shared).

Builds both benches as ``bench_tendon.py``'s ``bench()`` does (simulate, ingest, calibrate; seed 0),
then times every test case's estimate; ``--tracking`` adds ``bench_tendon.py --tracking-only``'s
scenario (from the ``benchmarks/`` next to the imported ``crest``'s ``src/``).  ``--save out.npz`` keeps every estimate (x, cov, s, magnitude, their sigma, moment; with
``--tracking`` every frame's too) to compare two trees bitwise (``--compare a.npz b.npz``).  Alternate two trees in one shell, e.g.
``PYTHONPATH=/tmp/wt/src python benchmarks/bench_tendon_cpu.py`` and without ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from crest.benches.tendon import write_bench_inputs
from crest.estimation._tendon import estimate_case
from crest.pipeline.calibrate import calibrate
from crest.pipeline.calibrate_tendon import case_registration_priors, registration_prior
from crest.pipeline.estimate_tendon import _problem
from crest.pipeline.ingest import ingest, read_ingested
from crest.pipeline.simulate import simulate
from crest.schemas import load_config


def problems(root: Path):
    """``[(robot, case, K, problem)]`` of every test case of both benches (seed 0), as ``bench()``."""
    out = []
    for robot in ("1dof", "2dof"):
        loads = write_bench_inputs(root / f"in-{robot}", robot, paired=False)
        ds = root / f"ds-{robot}"
        simulate(loads, loads.with_name("crest.toml"), ds, overwrite=True, log=lambda m: None, seed=0)
        ingest(ds, log=lambda m: None)
        table, _ = calibrate(ds, log=lambda m: None)
        rho = float(table["value"].iloc[0])
        cfg = load_config(ds / "crest.toml")
        shapes, tensions = read_ingested(ds / "crest-out", n_disks=len(cfg.robot.disks))
        cases = pd.read_csv(ds / "cases.csv")
        zeta = registration_prior(ds / "crest-out")
        zcov = case_registration_priors(cfg, ds / "crest-out", list(cases.case))
        zcov = {} if zcov is None else dict(zip(cases.case, zcov))
        for c in cases.itertuples():
            if c.role == "test":
                out.append((robot, c.case, int(c.n_loads), _problem(cfg, tensions[c.case], shapes[c.case], rho, int(c.n_loads), zeta, zcov.get(c.case))))
    return out


def compare(a, b) -> int:
    A, B = np.load(a), np.load(b)
    differ = [k for k in A.files if k not in B.files or not np.array_equal(A[k], B[k], equal_nan=True)]
    print(f"{len(A.files)} arrays, {len(differ)} not bitwise equal" + (f": {', '.join(differ[:10])}" if differ else ""))
    return 1 if differ else 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracking", action="store_true", help="also the tracking scenario of bench_tendon.py --tracking-only")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--save", default=None, help="npz of every estimate (to compare two trees)")
    ap.add_argument("--compare", nargs=2, default=None, metavar=("A", "B"))
    args = ap.parse_args()
    if args.compare:
        sys.exit(compare(*args.compare))
    saved, rows = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for robot, case, K, pb in problems(Path(tmp)):
            t = time.process_time()
            est = estimate_case(pb)
            rows.append((K, time.process_time() - t))
            for f in ("x", "cov", "s", "s_std", "magnitude", "magnitude_std", "moment"):
                saved[f"{robot}-{case}-{f}"] = getattr(est, f)
    t = np.array(rows)
    print("| cases | median CPU per case [s] | total CPU [s] |\n|---|---|---|")
    for name, m in (("one load", t[:, 0] == 1), ("two loads", t[:, 0] == 2), ("all", t[:, 0] > 0)):
        print(f"| {name} ({int(m.sum())}) | {np.median(t[m, 1]):.4f} | {t[m, 1].sum():.3f} |")
    if args.tracking:
        # the tracking scenario of the measured tree's own bench_tendon.py (its src/../benchmarks)
        import crest

        sys.path.insert(0, str(Path(crest.__file__).resolve().parents[2] / "benchmarks"))
        import bench_tendon

        track = bench_tendon.track

        def recorded(pbs, **kw):  # every frame's estimate is saved too
            for k, est in enumerate(track(pbs, **kw)):
                for f in ("x", "cov", "s", "s_std", "magnitude", "magnitude_std", "moment"):
                    saved[f"track-{k}-{f}"] = getattr(est, f)
                yield est

        bench_tendon.track = recorded
        fps, t_first, e_mag, e_loc, fps_cpu, _ = bench_tendon.tracking(args.frames, "ekf")
        print(f"\ntracking ({args.frames} frames): {fps_cpu:.1f} frames/s CPU ({fps:.1f} wall), first frame {t_first:.2f} s wall, errors {e_mag:.4f} N / {e_loc:.3f} cm")
    if args.save:
        np.savez(args.save, **saved)


if __name__ == "__main__":
    main()
