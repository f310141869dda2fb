"""The real-camera bench (issue 14): load errors through tilted, distorted cameras calibrated from
simulated chessboards, against the frontal distortion-free camera on the same cases.

For each rod of the dissertation's bench (:mod:`crest.benches.rod`: 200 mm at 0.2 mm/px, 300 mm
at 0.21 mm/px) and each camera (tilt about both plane axes, radial distortion ``k1``), the cases are
rendered by ``crest simulate`` with ``[simulate.camera]`` (10 chessboard views and the plane board,
the same camera), then ``crest run`` calibrates, segments and estimates.  ``benchmarks/bench_camera.py``
prints the tables; ``tests/pipeline/test_camera_bench.py`` runs it at a reduced size.

Every camera, the frontal one included, renders the rod's coverage from ``SUPERSAMPLE`` x
``SUPERSAMPLE`` sub-samples per pixel (``crest simulate``'s default is 3).  At 3 the rod's edges
are quantised to 1/3 px: a rod within ~1 deg of a pixel axis shows a staircase ~35 px long and up
to 1/6 px high per edge that the centreline follows (a real sensor integrates over the pixel).  The
bench's frontal camera has the rod along a pixel row with its edges on pixel boundaries, where 3
sub-samples are exact, while a tilted camera sees it at ~0.5 deg off the row: the comparison
measured the renderer, not the camera (benchmarks/README.md, "Real cameras").
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write_csv, atomic_write_text
from .rod import bench_loads, write_bench

#: (tilt [deg], k1) of the issue's acceptance bench
CONDITIONS = [(t, k) for t in (0.0, 3.0, 6.0, 10.0) for k in (-0.15, 0.0, 0.1)]
#: the tilt's split between the camera's row and column axes (unit length)
TILT_AXES = (0.6, 0.8)
#: sub-samples per pixel (each way) of the rendered rod: edges quantised to 1/SUPERSAMPLE px
SUPERSAMPLE = 9


def camera_section(tilt: float, k1: float, views: int = 10, distance_mm: float = 400.0, calibration: bool = True) -> str:
    a, b = (round(tilt * w, 6) for w in TILT_AXES)
    text = f"\n[simulate.camera]\ndistance_mm = {distance_mm}\ntilt_deg = [{a}, {b}]\nk1 = {k1}\nviews = {views}\n"
    return text if calibration else text + "calibration = false\n"


def _errors(ds: Path, out: Path) -> pd.DataFrame:
    est = pd.read_parquet(out / "estimates.parquet")
    truth = pd.read_csv(ds / "truth.csv")
    rows = []
    for case, t in truth[truth["load"] > 0].groupby("case"):
        e = est[(est["case"] == case) & (est["load"] > 0)].sort_values("s_mm")
        t = t.sort_values("s_mm")
        if len(e) != len(t):  # no estimate (a failed case) or not as many loads: each true load refused
            rows.extend({"case": case, "load": int(k), "ok": False} for k in t["load"])
            continue
        for (_, ei), (_, ti) in zip(e.iterrows(), t.iterrows()):
            ds_, dF = ei["s_mm"] - ti["s_mm"], ei["magnitude_N"] - ti["magnitude_N"]
            rows.append({
                "case": case, "load": int(ti["load"]), "ok": bool(ei["converged"]),
                "s_err_mm": abs(ds_), "F_err_rel": abs(dF) / ti["magnitude_N"],
                "s_cover": abs(ds_) <= ei["s_std_mm"], "F_cover": abs(dF) <= ei["magnitude_std_N"],
            })  # fmt: skip
    return pd.DataFrame(rows)


def segment_time(ds: Path, out: Path, repeat: int = 3) -> float:
    """Median time [s] to read and segment one image of ``ds`` (camera model loaded once)."""
    from ..engine import CaseFailed
    from ..pipeline.calibrate_camera import camera_model
    from ..pipeline.segment import find_images, segment_image
    from ..schemas import load_config

    cfg = load_config(ds / "crest.toml")
    model = camera_model(ds, cfg, out, log=lambda m: None)
    extra = (model[0],) if model is not None else ()
    times = []
    for case, path in find_images(ds / "images")[0]:
        for _ in range(repeat):
            t = time.perf_counter()
            try:
                segment_image((case, path, cfg, None, False, *extra))
            except CaseFailed:  # recorded by the run (a failure row)
                break
            times.append(time.perf_counter() - t)
    return float(np.median(times)) if times else float("nan")


def run_condition(root, L_mm: int, cases, condition: tuple | None, *, seed: int = 0, views: int = 10, calibration: bool = True, supersample: int = SUPERSAMPLE, log=lambda m: None) -> dict:
    """Simulate, calibrate, segment and estimate one rod with one camera ``(tilt, k1)`` (None: frontal).

    ``calibration = False``: the same camera on a contract-1 dataset (``mm_per_px`` the true local
    scale at the base, as a ruler there gives it): what crest did before issue 14, and its warnings.
    ``supersample``: the renderer's sub-samples per pixel (see the module's docstring)."""
    from ..pipeline.run import run
    from ..pipeline.simulate import simulate
    from ..synth import RenderOptions

    root = Path(root)
    src = write_bench(root / "_bench")[L_mm]
    loads = bench_loads(L_mm)
    loads = loads[loads["case"].isin(cases)]
    camera = None if condition is None else camera_section(*condition, views=views, calibration=calibration)
    name = "frontal" if condition is None else f"tilt {condition[0]:g} deg, k1 {condition[1]:+g}" + ("" if calibration else " (contract 1, mm_per_px)")
    d = root / (f"rod-{L_mm}-" + ("frontal" if condition is None else f"t{condition[0]:g}-k{condition[1]:+g}") + ("" if calibration else "-c1") + f"-s{seed}")
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_csv(loads, d / "LOADS.csv")
    atomic_write_text(d / "sim.toml", (src / "crest.toml").read_text() + (camera or ""))
    t = time.perf_counter()
    failures = simulate(d / "LOADS.csv", d / "sim.toml", d / "ds", options=RenderOptions(supersample=supersample), seed=seed, overwrite=True, log=log)
    t_sim = time.perf_counter() - t
    out = d / "ds" / "crest-out"
    import logging

    lines = []
    handler = logging.Handler(logging.INFO)
    handler.emit = lambda rec: lines.append(rec.getMessage())
    logger = logging.getLogger("crest.segment")
    logger.addHandler(handler)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    try:
        runs = run(d / "ds", out, verbosity=0, echo=log)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
    warned = sum("warning:" in ln for ln in lines)
    t_cal = sum(r.elapsed for r in runs if r.name == "calibrate")
    err = _errors(d / "ds", out)
    fails = sum(len(r.failures) for r in runs) + len(failures)
    cal = {}
    if (out / "calibration.parquet").exists():
        c = pd.read_parquet(out / "calibration.parquet").set_index("parameter")["value"]
        cal = {k: float(c[k]) for k in ("reprojection_rms_px", "plane_reprojection_rms_px", "plane_tilt_deg") if k in c}
    return {"L": L_mm, "camera": name, "errors": err, "failures": fails, "warned": warned, "t_sim": t_sim, "t_calibrate": t_cal, "t_segment": segment_time(d / "ds", out), **cal}


def summary(results: list) -> pd.DataFrame:
    """One row per camera: mean location / relative magnitude errors, 1-sigma coverage, failures, times."""
    rows = []
    for cam in dict.fromkeys(r["camera"] for r in results):
        rs = [r for r in results if r["camera"] == cam]
        e = pd.concat([r["errors"] for r in rs], ignore_index=True)
        good = e[e.get("ok", pd.Series(dtype=bool)).astype(bool)] if "s_err_mm" in e else e.iloc[0:0]
        rows.append({
            "camera": cam,
            "loads": len(good), "refused": int(len(e) - len(good)), "failure_rows": sum(r["failures"] for r in rs),
            "s_err_mm": good["s_err_mm"].mean() if len(good) else np.nan,
            "F_err_pct": 100 * good["F_err_rel"].mean() if len(good) else np.nan,
            "s_cover_pct": 100 * good["s_cover"].mean() if len(good) else np.nan,
            "F_cover_pct": 100 * good["F_cover"].mean() if len(good) else np.nan,
            "reproj_px": max((r.get("reprojection_rms_px", np.nan) for r in rs), default=np.nan),
            "plane_px": max((r.get("plane_reprojection_rms_px", np.nan) for r in rs), default=np.nan),
            "warned": sum(r["warned"] for r in rs),
            "t_calibrate_s": max(r["t_calibrate"] for r in rs),
            "t_segment_ms": 1e3 * float(np.mean([r["t_segment"] for r in rs])),
        })  # fmt: skip
    return pd.DataFrame(rows)


def run_bench(root, cases: dict, conditions=CONDITIONS, *, seeds=(0,), views: int = 10, calibration: bool = True, frontal: bool = True, supersample: int = SUPERSAMPLE, log=lambda m: None) -> pd.DataFrame:
    """``cases``: ``{L_mm: [case ids]}``; the frontal camera first (unless ``frontal = False``), then
    ``conditions``; each with every noise seed of ``seeds`` (one row per camera over all of them)."""
    results = []
    for cond in ([None] if frontal else []) + list(conditions):
        for seed in seeds:
            for L_mm, ids in cases.items():
                r = run_condition(root, L_mm, ids, cond, seed=seed, views=views, calibration=calibration, supersample=supersample, log=log)
                results.append(r)
                log(f"{r['camera']} rod-{L_mm} seed {seed}: {len(r['errors'])} loads, {r['failures']} failures")
    return summary(results)
