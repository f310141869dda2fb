"""``crest ingest``: ``tracker.csv`` + ``tensions.csv`` -> ``shapes.parquet`` + ``tensions.parquet``.

Kind ``tendon-tracker``.  Marker ``k`` (1-based) sits on disk ``disks_mm[k-1]``;
``shapes.parquet`` gets one row per disk (``point = k - 1``, ``s_mm`` the disk's
arc length) and ``tensions.parquet`` one row per tendon (``case, tendon,
tension_N``, in crest.toml order).  A case with missing, duplicated or
non-finite markers, a marker beyond the disks, positions that a backbone of
this length cannot reach from the base (wrong units or a tracker frame far
from the base frame), or missing / unknown / negative tensions is recorded in
``failures.parquet`` (stage ``ingest``) and left out; the others are written.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import SHAPES_COLUMNS, CrestInputError, check_case_id, load_config, read_csv, typed_frame
from ._io import atomic_write_parquet, output_dir, record_failures

TENSIONS_PARQUET_COLUMNS = {"case": "string", "tendon": "string", "tension_N": "float64"}
KIND = "tendon-tracker"
#: slack on the reach tests, in units of the registration prior (a few sigma) [-]
REACH_SIGMAS = 5.0


def _float_or_nan(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.nan


def _tendon_config(dataset):
    cfg = load_config(Path(dataset) / "crest.toml")
    if cfg.kind != KIND:
        raise CrestInputError(Path(dataset) / "crest.toml", f"crest ingest reads kind {KIND}, got {cfg.kind!r}", field="[dataset] kind")
    return cfg


def case_list(dataset, tracker_cases) -> list[str]:
    """Cases of ``cases.csv`` if present (in its order), else those of the tracker file."""
    path = Path(dataset) / "cases.csv"
    if path.exists():
        df = read_csv(path, {"case": "str"}, what="cases file")
        for i, c in enumerate(df["case"]):
            check_case_id(c, path, row=i + 2)
        dup = df["case"][df["case"].duplicated()]
        if len(dup):
            raise CrestInputError(path, "case listed twice", case=str(dup.iloc[0]), field="case")
        return [str(c) for c in df["case"]]
    return list(dict.fromkeys(tracker_cases))


def _check_case_markers(cfg, case, g, tr_path):
    """``(D, 3)`` positions [m] of one case's markers, or raise ValueError with the reason."""
    rc = cfg.robot
    D = len(rc.disks)
    pos = np.full((D, 3), np.nan)
    for row in g.itertuples(index=False):
        k = row.marker
        if k < 1 or k > D:
            raise ValueError(f"{tr_path.name} row {row.row}: marker {k} is beyond the {D} disks (markers are 1-based)")
        if not np.all(np.isnan(pos[k - 1])):
            raise ValueError(f"{tr_path.name} row {row.row}: marker {k} listed twice")
        xyz = [_float_or_nan(getattr(row, c)) for c in ("x_mm", "y_mm", "z_mm")]
        for c, v in zip(("x_mm", "y_mm", "z_mm"), xyz):
            if not math.isfinite(v):
                raise ValueError(f"{tr_path.name} row {row.row}: field {c!r}: not a finite number: {getattr(row, c)!r}")
        pos[k - 1] = np.array(xyz) * 1e-3
    missing = [str(k + 1) for k in range(D) if np.isnan(pos[k, 0])]
    if missing:
        raise ValueError(f"{tr_path.name}: marker(s) {', '.join(missing)} missing (needs one per disk, 1-{D})")
    # reach: a backbone that barely stretches cannot put disk k further than s_k from the base,
    # nor two disks further apart than their arc-length difference
    tol = REACH_SIGMAS * (cfg.tracker.registration + cfg.tracker.sigma)
    s = np.asarray(rc.disks)
    dist = np.linalg.norm(pos, axis=1)
    k = int(np.argmax(dist - s))
    if dist[k] > s[k] + tol:
        raise ValueError(
            f"{tr_path.name}: marker {k + 1} is {dist[k] * 1e3:.1f} mm from the base but its disk is at s = {s[k] * 1e3:.1f} mm "
            "(tracker frame far from the base frame, or not millimetres?)"
        )
    chord = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    ds = np.diff(s)
    bad = np.nonzero((chord > ds + 2 * REACH_SIGMAS * cfg.tracker.sigma) | (chord < 0.3 * ds))[0]
    if len(bad):
        j = int(bad[0])
        raise ValueError(
            f"{tr_path.name}: markers {j + 1} and {j + 2} are {chord[j] * 1e3:.2f} mm apart but their disks {ds[j] * 1e3:.1f} mm "
            "(units must be mm; markers in disk order)"
        )
    return pos


def read_tracker_dataset(dataset):
    """Validate a tendon-tracker dataset: ``(cfg, shapes, tensions, failures)``.

    ``shapes`` {case: (D, 3) [m]}, ``tensions`` {case: (T,) [N]} for good cases;
    ``failures`` [(case, reason)].  Whole-file problems raise CrestInputError.
    """
    dataset = Path(dataset)
    cfg = _tendon_config(dataset)
    rc = cfg.robot
    tr_path = dataset / "tracker.csv"
    tr = read_csv(tr_path, {"case": "str", "marker": "int", "x_mm": "str", "y_mm": "str", "z_mm": "str"}, what="tracker file")
    tr["row"] = np.arange(len(tr)) + 2
    for i, c in enumerate(tr["case"]):
        check_case_id(c, tr_path, row=i + 2)
    te_path = dataset / "tensions.csv"
    te = read_csv(te_path, {"case": "str", "tendon": "str", "tension_N": "float"}, what="tensions file")
    te["row"] = np.arange(len(te)) + 2
    cases = case_list(dataset, tr["case"])
    by_case_tr = {str(c): g for c, g in tr.groupby("case", sort=False)}
    by_case_te = {str(c): g for c, g in te.groupby("case", sort=False)}
    names = rc.tendon_names
    shapes, tensions, failures = {}, {}, []
    for case in cases:
        try:
            if case not in by_case_tr:
                raise ValueError(f"{tr_path.name}: no markers for this case")
            pos = _check_case_markers(cfg, case, by_case_tr[case], tr_path)
            if case not in by_case_te:
                raise ValueError(f"{te_path.name}: no tensions for this case")
            tau = np.full(len(names), np.nan)
            for row in by_case_te[case].itertuples(index=False):
                if row.tendon not in names:
                    raise ValueError(f"{te_path.name} row {row.row}: unknown tendon {row.tendon!r} (crest.toml has {', '.join(names)})")
                j = names.index(row.tendon)
                if not np.isnan(tau[j]):
                    raise ValueError(f"{te_path.name} row {row.row}: tendon {row.tendon!r} listed twice")
                if row.tension_N < 0:
                    raise ValueError(f"{te_path.name} row {row.row}: field 'tension_N': tension must not be negative, got {row.tension_N:g} N")
                tau[j] = row.tension_N
            missing = [n for n, t in zip(names, tau) if np.isnan(t)]
            if missing:
                raise ValueError(f"{te_path.name}: no tension for tendon(s) {', '.join(missing)}")
        except ValueError as e:
            failures.append((case, str(e)))
            continue
        shapes[case] = pos
        tensions[case] = tau
    for case in by_case_tr:
        if case not in cases:
            failures.append((case, f"{tr_path.name}: case not listed in cases.csv"))
    return cfg, shapes, tensions, failures


def shapes_frame(cfg, shapes) -> pd.DataFrame:
    s_mm = np.asarray(cfg.robot.disks) * 1e3
    rows = {"case": [], "point": [], "s_mm": [], "x_mm": [], "y_mm": [], "z_mm": []}
    for case, pos in shapes.items():
        D = len(pos)
        rows["case"] += [case] * D
        rows["point"] += list(range(D))
        rows["s_mm"] += list(s_mm)
        for i, c in enumerate(("x_mm", "y_mm", "z_mm")):
            rows[c] += list(pos[:, i] * 1e3)
    return typed_frame(rows, SHAPES_COLUMNS)


def tensions_frame(cfg, tensions) -> pd.DataFrame:
    names = cfg.robot.tendon_names
    rows = [(case, n, float(t)) for case, tau in tensions.items() for n, t in zip(names, tau)]
    return typed_frame(pd.DataFrame(rows, columns=list(TENSIONS_PARQUET_COLUMNS)), TENSIONS_PARQUET_COLUMNS)


#: the dataset files ingest reads (DATASET-relative patterns): its outputs' ``inputs_digest``
INGEST_INPUTS = ("crest.toml", "cases.csv", "tracker.csv", "tensions.csv", "tracker/*.csv")


def ingest(dataset, out=None, *, log=print):
    """Run the stage; returns the list of ``(case, reason)`` failures."""
    cfg, shapes, tensions, failures = read_tracker_dataset(dataset)
    out_dir = output_dir(dataset, out)
    from ._runner import digest_inputs

    made_by = digest_inputs(dataset, INGEST_INPUTS)
    atomic_write_parquet(shapes_frame(cfg, shapes), out_dir / "shapes.parquet", inputs_digest=made_by)
    atomic_write_parquet(tensions_frame(cfg, tensions), out_dir / "tensions.parquet", inputs_digest=made_by)
    record_failures(out_dir, "ingest", failures, inputs_digest=made_by)
    for case, reason in failures:
        log(f"ingest: {case}: {reason}")
    return failures


def _inputs(dataset):
    d = Path(dataset)
    return [d / "crest.toml", d / "tracker.csv", d / "tensions.csv"] + ([d / "cases.csv"] if (d / "cases.csv").exists() else [])


def ensure_ingested(dataset, out=None, *, log=print) -> Path:
    """Run :func:`ingest` if ``shapes.parquet``/``tensions.parquet`` are missing or older than the inputs."""
    out_dir = output_dir(dataset, out)
    outs = [out_dir / "shapes.parquet", out_dir / "tensions.parquet"]
    newest = max(p.stat().st_mtime_ns for p in _inputs(dataset) if p.exists())
    if not all(p.exists() for p in outs) or min(p.stat().st_mtime_ns for p in outs) < newest:
        ingest(dataset, out, log=log)
    return out_dir


def read_ingested(out_dir):
    """``(shapes {case: (D, 3) m}, tensions {case: (T,) N})`` from DIR, in file order."""
    out_dir = Path(out_dir)
    sh = pd.read_parquet(out_dir / "shapes.parquet")
    te = pd.read_parquet(out_dir / "tensions.parquet")
    shapes = {str(c): g.sort_values("point")[["x_mm", "y_mm", "z_mm"]].to_numpy(float) * 1e-3 for c, g in sh.groupby("case", sort=False)}
    tensions = {str(c): g["tension_N"].to_numpy(float) for c, g in te.groupby("case", sort=False)}
    return shapes, tensions
