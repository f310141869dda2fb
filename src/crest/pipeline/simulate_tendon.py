"""``crest simulate`` for kind ``tendon-tracker``: tensions + point loads -> tracker dataset.

Reads ``LOADS.csv`` (``case, load, s_mm, fx_N, fy_N``: point loads in the
backbone's local normal plane) and ``tensions.csv`` beside it (``case, tendon,
tension_N``), and optionally ``cases.csv`` beside it (its ``role`` and any
other columns are carried into the dataset's ``cases.csv``).  Each case is
solved with the config's linear density and gravity on a grid 4x finer than
estimation's; the dataset gets ``tracker.csv`` (marker k at disk k, seeded
Gaussian noise), ``tensions.csv`` (seeded noise, clipped at 0), ``cases.csv``,
``truth.csv`` and ``true_shapes.parquet``.

Real-tracker data (contract 2), as the config's ``[tracker]`` describes it:

* ``base_markers_mm``: the markers are written in a tracker frame -- the base
  frame moved by the rigid pose ``tracker_pose`` (default :data:`TRACKER_POSE`:
  rotated, ~1.4 m from the tracker's origin) -- together with the base markers
  (``marker`` = their names), each with its own seeded noise.  The disk markers'
  noise is the same draw as without base markers (paired comparisons).
* ``units = "m"``: ``tracker.csv`` in metres.
* ``format = "motive"``: one OptiTrack Motive export per case,
  ``tracker/<case>.csv`` (:func:`crest.schemas._motive.motive_text`, unit
  ``motive_units``), ``motive_frames`` frames that scatter about each marker's
  noisy position with the tracker noise (per axis) and are occluded with
  probability ``motive_occlusion`` (each marker is seen at least once); over the
  frames where it is seen, a marker's mean is exactly the crest-format position.
  A rigid body ``Base`` and an unlabeled marker are written too, as Motive does.
* dropped markers: a column ``drop_markers`` in the ``cases.csv`` beside
  LOADS.csv (disk numbers and base-marker names, separated by spaces or ``;``)
  leaves those markers out of that case.
"""

from __future__ import annotations

import math
import shutil
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from ..mechanics import PointLoads, solve_tendon
from ..mechanics._tendon import TENDON_STEPS
from ..schemas import TRUE_SHAPES_COLUMNS, TRUTH_COLUMNS, CrestInputError, check_case_id, read_csv, typed_frame
from .._files import atomic_write_csv, atomic_write_parquet, atomic_write_text, staged_directory
from ._simulation import inputs_digest, read_loads

TRUTH_STEPS = 4 * TENDON_STEPS
TRUE_SHAPE_SPACING = 0.25e-3
TRACKER_COLUMNS = ["case", "marker", "x_mm", "y_mm", "z_mm"]
TENSIONS_COLUMNS = ["case", "tendon", "tension_N"]
#: default pose of the base frame in the tracker's frame: (rotation vector [deg], translation [mm])
TRACKER_POSE = ((25.0, -40.0, 110.0), (850.0, 1100.0, -420.0))


def rotation_from_vector_deg(rv) -> np.ndarray:
    """Rotation matrix of a rotation vector [deg] (Rodrigues)."""
    from ..estimation import rotation

    return rotation(np.radians(np.asarray(rv, dtype=float))[None])[0]


def _drops(extra_cases, case, cfg, path) -> set:
    if extra_cases is None or "drop_markers" not in extra_cases:
        return set()
    vals = extra_cases.loc[extra_cases["case"] == case, "drop_markers"]
    raw = str(vals.iloc[0]) if len(vals) else ""
    labels = {x for x in raw.replace(";", " ").split() if x and x.lower() != "nan"}
    known = {str(k) for k in range(1, len(cfg.robot.disks) + 1)} | set(cfg.tracker.base_marker_names)
    bad = sorted(labels - known)
    if bad:
        raise CrestInputError(path, f"unknown marker(s) {', '.join(bad)} (disk numbers 1-{len(cfg.robot.disks)} or base-marker names)", case=case, field="drop_markers")
    return labels


def _motive_frames(markers, *, frames, noise_m, occlusion, rng):
    """``{name: (frames, 3)}``: each marker's frames about its position, NaN where occluded; mean exact over the seen ones."""
    out = {}
    for name, p in markers.items():
        seen = rng.random(frames) >= occlusion
        seen[rng.integers(frames)] = True
        dev = rng.normal(0.0, noise_m, (frames, 3))
        dev[seen] -= dev[seen].mean(axis=0)
        F = np.where(seen[:, None], p[None] + dev, np.nan)
        out[name] = F
    return out


def read_tensions(path, names, cases=None) -> dict[str, np.ndarray]:
    """``tensions.csv`` -> ``{case: (T,) tensions [N]}`` in config tendon order; validated."""
    df = read_csv(path, {"case": "str", "tendon": "str", "tension_N": "float"}, what="tensions file")
    index = {n: i for i, n in enumerate(names)}
    out: dict[str, np.ndarray] = {}
    seen = set()
    for i, row in enumerate(df.itertuples(index=False)):
        check_case_id(row.case, path, row=i + 2)
        if row.tendon not in index:
            raise CrestInputError(path, f"unknown tendon {row.tendon!r} (crest.toml has {', '.join(names)})", case=row.case, row=i + 2, field="tendon")
        if row.tension_N < 0:
            raise CrestInputError(path, f"tension must not be negative, got {row.tension_N:g} N", case=row.case, row=i + 2, field="tension_N")
        if (row.case, row.tendon) in seen:
            raise CrestInputError(path, f"tendon {row.tendon!r} listed twice", case=row.case, row=i + 2, field="tendon")
        seen.add((row.case, row.tendon))
        out.setdefault(row.case, np.full(len(names), np.nan))[index[row.tendon]] = row.tension_N
    return out


def _noise_rng(seed, case, what):
    return np.random.default_rng(zlib.crc32(f"{seed}:{what}:{case}".encode()))


def simulate_tendon(
    cfg, loads_csv, config_path, out, *, seed=0, overwrite=False, log=print, tracker_noise_mm=0.2, tension_noise_N=0.05,
    tracker_pose=None, motive_frames=10, motive_units="Meters", motive_occlusion=0.1,
):
    """Build the dataset folder ``out``; returns ``[(case, reason)]`` failures.

    ``tracker_pose`` ``(rotation vector [deg], translation [mm])`` of the base frame in
    the tracker's frame (used only with ``[tracker] base_markers_mm``; default
    :data:`TRACKER_POSE`); ``motive_*``: the Motive exports (``[tracker] format = "motive"``).
    """
    rc = cfg.robot
    if rc.linear_density is None:
        raise CrestInputError(config_path, "crest simulate needs the linear density to apply gravity", field="[robot] linear_density_kg_per_m")
    if tracker_noise_mm < 0 or tension_noise_N < 0:
        raise CrestInputError(None, "noise levels must not be negative")
    robot = rc.robot()
    cases = read_loads(loads_csv, rc.length)
    tens_path = Path(loads_csv).with_name("tensions.csv")
    tensions = read_tensions(tens_path, rc.tendon_names)
    extra_cases = None
    cases_path = Path(loads_csv).with_name("cases.csv")
    if cases_path.exists() and cases_path.resolve() != (Path(out) / "cases.csv").resolve():
        extra_cases = read_csv(cases_path, {"case": "str"}, what="cases file")
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise CrestInputError(out, "output folder exists and is not empty (pass --overwrite to replace it)")
    tc = cfg.tracker
    if tc.base_markers:
        rv, tt = TRACKER_POSE if tracker_pose is None else tracker_pose
        pose_R, pose_t = rotation_from_vector_deg(rv), np.asarray(tt, dtype=float) * 1e-3
    else:
        pose_R, pose_t = np.eye(3), np.zeros(3)
    unit = {"mm": 1e-3, "m": 1.0}[tc.units]
    motive_files = {}
    failures = []
    tracker_rows, tension_rows, truth_rows, case_rows, shape_frames = [], [], [], [], []
    s_true = np.linspace(0.0, rc.length, int(np.ceil(rc.length / TRUE_SHAPE_SPACING)) + 1)
    for case, loads in cases.items():
        tau = tensions.get(case)
        if tau is None or np.any(np.isnan(tau)):
            missing = [n for n, t in zip(rc.tendon_names, tau if tau is not None else [np.nan] * len(rc.tendon_names)) if np.isnan(t)]
            failures.append((case, f"{tens_path.name}: no tension for tendon(s) {', '.join(missing)}"))
            log(f"simulate: {case}: {failures[-1][1]}")
            continue
        s = loads["s_mm"].to_numpy(float) * 1e-3
        F = np.zeros((len(s), 3))
        F[:, 0] = loads["fx_N"].to_numpy(float)
        F[:, 1] = loads["fy_N"].to_numpy(float)
        res = solve_tendon(robot, tau, rc.linear_density, [(PointLoads(s=s, F=F, frame="local"), np.zeros(0))], steps=TRUTH_STEPS)
        if not res.converged[0]:
            failures.append((case, f"the robot model did not converge (tip residual {res.residual[0]:.2e})"))
            log(f"simulate: {case}: {failures[-1][1]}")
            continue
        sol = res.solution
        disks = sol.disk_positions()[0]
        noisy = disks + _noise_rng(seed, case, "tracker").normal(0.0, tracker_noise_mm, disks.shape) * 1e-3  # m
        drop = _drops(extra_cases, case, cfg, cases_path)
        seen = {str(k): p for k, p in enumerate(noisy, start=1)}
        if tc.base_markers:
            B = np.array([p for _, p in tc.base_markers])
            Bn = B + _noise_rng(seed, case, "base").normal(0.0, tracker_noise_mm, B.shape) * 1e-3
            seen.update(zip(tc.base_marker_names, Bn))
        seen = {k: pose_R @ p + pose_t for k, p in seen.items() if k not in drop}  # tracker frame [m]
        if tc.format == "motive":
            frames = _motive_frames(
                {(f"disk{k}" if k.isdigit() else k): p for k, p in seen.items()}, frames=motive_frames,
                noise_m=tracker_noise_mm * 1e-3, occlusion=motive_occlusion, rng=_noise_rng(seed, case, "motive"),
            )
            motive_files[case] = frames
        else:
            for k, p in seen.items():
                tracker_rows.append((case, int(k) if k.isdigit() else k, *(p / unit)))
        t_meas = np.maximum(tau + _noise_rng(seed, case, "tension").normal(0.0, tension_noise_N, tau.shape), 0.0)
        for name, t in zip(rc.tendon_names, t_meas):
            tension_rows.append((case, name, float(t)))
        p = sol.positions_at(s_true)[0]
        shape_frames.append(pd.DataFrame({"case": case, "s_mm": s_true * 1e3, "x_mm": p[:, 0] * 1e3, "y_mm": p[:, 1] * 1e3, "z_mm": p[:, 2] * 1e3}))
        # external loads in the base frame: R(s) F_local
        Fg = np.array([sol.R[0, np.searchsorted(sol.s[0], si)] @ Fi for si, Fi in zip(s, F)]).reshape(-1, 3)
        for k, (si, Fi) in enumerate(zip(s, F), start=1):
            truth_rows.append({"case": case, "load": k, "s_mm": si * 1e3, "magnitude_N": float(np.linalg.norm(Fi))})
        truth_rows.append({"case": case, "load": 0, "s_mm": math.nan, "magnitude_N": float(np.linalg.norm(Fg.sum(axis=0)))})
        case_rows.append({"case": case, "role": "test", "n_loads": len(s)})
    cases_df = pd.DataFrame(case_rows, columns=["case", "role", "n_loads"])
    if extra_cases is not None and len(cases_df):
        extra = extra_cases.drop(columns=[c for c in ("n_loads",) if c in extra_cases]).astype(object)
        cases_df = cases_df.drop(columns=[c for c in extra.columns if c != "case" and c in cases_df]).merge(extra, on="case", how="left")
        if "role" in cases_df:
            cases_df["role"] = cases_df["role"].where(cases_df["role"].notna() & (cases_df["role"] != ""), "test")
        cases_df = cases_df[["case", "role", "n_loads"] + [c for c in cases_df.columns if c not in ("case", "role", "n_loads")]]
    with staged_directory(out, overwrite=True) as stage:
        shutil.copyfile(config_path, stage / "crest.toml")
        if tc.format == "motive":
            from ..schemas._motive import motive_text

            for case, frames in motive_files.items():
                body = next(iter(frames.values()))
                extra = {"Unlabeled 1000": np.where(np.arange(len(body))[:, None] % 3 == 0, body + 0.05, np.nan)}
                quat = Rotation.from_matrix(pose_R).as_quat()  # x, y, z, w as Motive writes them
                rigid = {"Base": np.tile(np.concatenate([quat, pose_t]), (len(body), 1))}
                atomic_write_text(stage / "tracker" / f"{case}.csv", motive_text(frames, take_name=case, units=motive_units, rigid_bodies=rigid, unlabeled=extra))
        else:
            atomic_write_csv(pd.DataFrame(tracker_rows, columns=TRACKER_COLUMNS), stage / "tracker.csv")
        atomic_write_csv(pd.DataFrame(tension_rows, columns=TENSIONS_COLUMNS), stage / "tensions.csv")
        atomic_write_csv(cases_df, stage / "cases.csv")
        atomic_write_csv(typed_frame(pd.DataFrame(truth_rows, columns=list(TRUTH_COLUMNS)), TRUTH_COLUMNS), stage / "truth.csv")
        shapes = pd.concat(shape_frames, ignore_index=True) if shape_frames else pd.DataFrame(columns=list(TRUE_SHAPES_COLUMNS))
        made_by = inputs_digest(
            loads_csv, config_path, seed=seed, tracker_noise_mm=tracker_noise_mm, tension_noise_N=tension_noise_N,
            tracker_pose=tracker_pose, motive=(motive_frames, motive_units, motive_occlusion) if tc.format == "motive" else None,
            drops={c: sorted(_drops(extra_cases, c, cfg, cases_path)) for c in cases} if extra_cases is not None and "drop_markers" in extra_cases else None,
        )
        atomic_write_parquet(typed_frame(shapes, TRUE_SHAPES_COLUMNS), stage / "true_shapes.parquet", inputs_digest=made_by)
    return failures
