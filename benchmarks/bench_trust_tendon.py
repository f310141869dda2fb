"""Tendon estimator's sigma on data crest did not make (issue 15): coverage out of sample.

Truth from the independent reference of ``tests/_support/tendon_reference.py`` (composite-wrench
Rucker & Webster model, scipy DOP853 at rtol 1e-10, shooting on the tip rotation; no crest solver
code) for the virtual bench's robots and cases of Tables 4.2-4.4 (:mod:`crest.benches.tendon`:
1-DoF 18 cases, 2-DoF 8 cases, point loads in the backbone's local frame, gravity with the
published density).  Measurements as a tracker gives them:

* markers at the disks with white noise ``--noise`` [mm] per coordinate (``iid``), or
  (``corr``) a per-case rigid registration error of the marker set (rotation 0.5 sigma/100 mm
  per axis about the base, translation 0.5 sigma per axis) plus a smooth per-marker offset
  along the robot (Gaussian process over the disks, correlation length 2 disk spacings) of RMS
  0.5 sigma, plus white noise of RMS 0.5 sigma: about sigma per coordinate in all, little of it
  white; or (``prior``) white noise sigma after a rigid registration error drawn from the
  estimator's own registration prior (``[tracker]`` defaults 2 deg / 5 mm per axis, about the
  base): the data the posterior sigma is computed for (the other variants' registration error is
  zero or ~0.1 sigma, far inside that prior);
* tensions with the bench's noise (0.05 N, clipped at 0, as ``crest simulate``).

Each case is fitted by crest's tendon estimator as ``crest estimate`` calls it
(``pipeline.estimate_tendon._problem`` + ``estimate_case``, the config's solver; the tracker's
``sigma_mm`` set to the white-noise level a user would state, the true linear density: the
density's own calibration is not under test here).  Coverage: share of ``|error| <= k sigma`` over
every load's location and magnitude, binomial standard deviation.  Seeds 0-1 were used to look
at the sigma rule (tuning); the table's default seeds (100 and up) are held out.

    nice python benchmarks/bench_trust_tendon.py [--robots 1dof,2dof] [--noise 0.05,0.1,0.2,0.5]
        [--variants iid,corr] [--seeds 2] [--first-seed 100]

The reference solutions are cached in ``$TMPDIR/crest-tendon-reference`` (keyed by the robot,
the case and the reference's source), so a rerun spends its time on the fits.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

from _support import tendon_reference
from _support.tendon_reference import RefLoads, solve_tendon_reference
from bench_trust import cover

from crest.benches.tendon import bench_inputs, config_text
from crest.estimation import fit_tendon
from crest.pipeline.estimate_tendon import _problem
from crest.schemas import parse_config
from crest.schemas._config import tomllib

TENSION_NOISE = 0.05  # N, as the Tables 4.2-4.4 bench (crest simulate's default)
GP_DISKS = 2.0  # correlation length of the per-marker offsets [disk spacings]


def bench_config(robot):
    return parse_config(tomllib.loads(config_text(robot)), "crest.toml")


def cases_of(robot):
    """``[(case, tensions (T,), [(s [m], F_local (3,)), ...]), ...]`` of the bench's test cases."""
    loads, tens, cases = bench_inputs(robot, calibration=False)
    names = bench_config(robot).robot.tendon_names
    out = []
    for c in cases.case:
        ld = loads[loads.case == c]
        tt = tens[tens.case == c].set_index("tendon").tension_N
        pts = [(r.s_mm * 1e-3, (r.fx_N, r.fy_N, 0.0)) for r in ld.itertuples()]
        out.append((c, np.array([tt[n] for n in names], float), pts))
    return out


def reference_disks(robot, case, tau, pts, log):
    """Disk positions (D, 3) [m] of the reference solution, cached on disk."""
    src = Path(tendon_reference.__file__).read_bytes()
    key = hashlib.sha256(src + repr((robot, case, tau.tolist(), pts)).encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / "crest-tendon-reference" / f"{robot}-{case}-{key}.npy"
    if path.exists():
        return np.load(path)
    cfg = bench_config(robot)
    t = time.perf_counter()
    ref = solve_tendon_reference(cfg.robot.robot(), tau, cfg.robot.linear_density, RefLoads(points=tuple(pts)))
    log(f"reference {robot} {case}: {time.perf_counter() - t:.1f} s, base rotation {ref.residual:.1e} rad")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, ref.disks)
    return ref.disks


def crest_difference(robot, log):
    """Largest disk distance [m] between the reference and crest's own simulator (``solve_tendon``
    on ``crest simulate``'s grid) over the robot's cases: how different the data are."""
    from crest.mechanics import PointLoads, solve_tendon
    from crest.pipeline.simulate_tendon import TRUTH_STEPS

    cfg = bench_config(robot)
    worst = 0.0
    for case, tau, pts in cases_of(robot):
        ld = [(PointLoads(s=np.array([a for a, _ in pts]), F=np.array([F for _, F in pts], float), frame="local"), np.zeros(0))]
        sim = solve_tendon(cfg.robot.robot(), tau, cfg.robot.linear_density, ld, steps=TRUTH_STEPS).solution.disk_positions()[0]
        worst = max(worst, float(np.max(np.linalg.norm(sim - reference_disks(robot, case, tau, pts, log), axis=1))))
    return worst


def _rotation(rv):
    """Rotation matrix of a rotation vector [rad] (Rodrigues)."""
    th = np.linalg.norm(rv)
    K = np.array([[0, -rv[2], rv[1]], [rv[2], 0, -rv[0]], [-rv[1], rv[0], 0]])
    return np.eye(3) + (np.sin(th) / th if th else 1.0) * K + ((1 - np.cos(th)) / th**2 if th else 0.5) * K @ K


def measure(disks, noise, variant, rng, prior=None):
    """Tracker markers (D, 3) [m]: ``iid`` white noise, ``corr`` rigid + smooth + white (module
    docstring), or ``prior``: a rigid registration error drawn from the estimator's own registration
    prior ``prior = (rotation sigma [rad], translation sigma [m])`` about the base, plus white noise."""
    D = len(disks)
    if variant == "iid":
        return disks + rng.normal(0.0, noise, disks.shape)
    if variant == "prior":
        return disks @ _rotation(rng.normal(0.0, prior[0], 3)).T + rng.normal(0.0, prior[1], 3) + rng.normal(0.0, noise, disks.shape)
    part = 0.5 * noise
    R = _rotation(rng.normal(0.0, part / 0.1, 3))  # 0.5 sigma of displacement 100 mm from the base
    k = np.arange(D)
    C = np.exp(-0.5 * ((k[:, None] - k[None, :]) / GP_DISKS) ** 2) + 1e-10 * np.eye(D)
    smooth = np.linalg.cholesky(C) @ rng.normal(0.0, part, (D, 3))
    return disks @ R.T + rng.normal(0.0, part, 3) + smooth + rng.normal(0.0, part, disks.shape)


def fit_case(cfg, tau_true, markers, K, rng):
    tau = np.maximum(tau_true + rng.normal(0.0, TENSION_NOISE, tau_true.shape), 0.0)
    pb = _problem(cfg, tau, markers, cfg.robot.linear_density, K)
    t = time.perf_counter()
    est = fit_tendon(pb, solver=cfg.estimate.solver, max_iter=80)
    return est, time.perf_counter() - t


def run(robot, noise, variant, seeds, log):
    """Rows per load: errors and sigmas of location [m] and magnitude [N], fit flags."""
    base = bench_config(robot)
    cfg = dataclasses.replace(base, tracker=dataclasses.replace(base.tracker, sigma=0.5 * noise if variant == "corr" else noise))
    prior = (cfg.tracker.registration_angle, cfg.tracker.registration)
    rows, times = [], []
    for case, tau, pts in cases_of(robot):
        disks = reference_disks(robot, case, tau, pts, log)
        truth = sorted((s, float(np.linalg.norm(F))) for s, F in pts)
        for seed in seeds:
            rng = np.random.default_rng(zlib.crc32(f"{robot}:{case}:{variant}:{noise:.6g}:{seed}".encode()))
            est, dt = fit_case(cfg, tau, measure(disks, noise, variant, rng, prior), len(pts), rng)
            times.append(dt)
            o = np.argsort(est.s)
            for j, (s, F) in zip(o, truth):
                rows.append(dict(case=case, seed=seed, ds=est.s[j] - s, ss=est.s_std[j], dF=est.magnitude[j] - F, sF=est.magnitude_std[j], det=est.determined, conv=est.converged))
    return rows, times


def summary(rows):
    """One table row: errors and coverage over the determined fits' loads, coverage over all fits."""
    n_fit = len({(r["case"], r["seed"]) for r in rows})
    n_det = len({(r["case"], r["seed"]) for r in rows if r["det"]})

    def z_of(rs):
        zl = np.array([abs(r["ds"]) / r["ss"] for r in rs])
        zm = np.array([abs(r["dF"]) / r["sF"] for r in rs])
        return zl, zm

    det = [r for r in rows if r["det"]] or rows
    ds = np.array([r["ds"] for r in det]) * 1e3
    dF = np.array([r["dF"] for r in det])
    zl, zm = z_of(det)
    z = np.concatenate([zl, zm])
    (c1, e1), (c2, e2) = cover(z, 1), cover(z, 2)
    za = np.concatenate(z_of(rows))
    return (
        f"{np.mean(np.abs(ds)):.2f} mm | {np.mean(np.abs(dF)):.3f} N | {100 * c1:.0f} ± {100 * e1:.0f} % | {100 * c2:.0f} ± {100 * e2:.0f} % | "
        f"{100 * np.mean(zl <= 1):.0f} / {100 * np.mean(zm <= 1):.0f} % | {np.median(z):.2f} | {np.max(z):.1f} | "
        f"{100 * np.mean(za <= 1):.0f} / {100 * np.mean(za <= 2):.0f} % | {n_det}/{n_fit}"
    )


HEADER = (
    "| robot | noise (mm) | variant | location error | magnitude error | 1σ coverage | 2σ coverage | 1σ loc / mag | median abs z | max abs z "
    "| all fits 1σ / 2σ | determined |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", default="1dof,2dof")
    ap.add_argument("--noise", default="0.05,0.1,0.2,0.5", help="tracker noise [mm], comma list")
    ap.add_argument("--variants", default="iid,corr")
    ap.add_argument("--seeds", type=int, default=2, help="noise draws per case and row")
    ap.add_argument("--first-seed", type=int, default=100, help="0-1 were the tuning seeds")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--csv", help="write every load's errors and sigmas here")
    a = ap.parse_args(argv)
    log = (lambda m: None) if a.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    t0 = time.perf_counter()
    print(f"seeds {seeds.start}-{seeds.stop - 1}, tension noise {TENSION_NOISE} N")
    for robot in a.robots.split(","):
        print(f"{robot}: reference vs crest simulate's solver, largest disk difference over the cases {crest_difference(robot, log) * 1e3:.1e} mm")
    print()
    print(HEADER)
    all_t, table = [], []
    for robot in a.robots.split(","):
        for variant in a.variants.split(","):
            for nz in [float(x) * 1e-3 for x in a.noise.split(",") if x]:
                rows, times = run(robot, nz, variant, seeds, log)
                all_t += times
                table += [dict(robot=robot, noise_mm=nz * 1e3, variant=variant, **r) for r in rows]
                print(f"| {robot} | {nz * 1e3:g} | {variant} | {summary(rows)} |", flush=True)
    if a.csv:
        import pandas as pd

        pd.DataFrame(table).to_csv(a.csv, index=False)
    print(f"\n{len(all_t)} fits, median {np.median(all_t):.2f} s; total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
